"""The paper's tabletop setting (Sec. V) in one place: arms, objects, timing, humans, gains.

Every artefact (dataset, predictor, policy, table) saves `asdict(SceneConfig())` beside it, and a
loader compares it against the scene it is used with.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import cast

from safefilters.arm import ArmParams
from safefilters.computed_torque import PDGains

MUG, BOTTLE = 0, 1
CLASS_NAMES = ("mug", "bottle")


@dataclass(frozen=True)
class HumanConfig:
    """The simulated human (paper Sec. V; docs/architecture.md names where humans live)."""

    gains: PDGains = PDGains(kp=6.0, kd=4.9)  # a little quicker than the robot's nominal law
    torque_noise_std: float = 1.0  # N·m, Gaussian, per joint and step
    # how the human reads the robot's goal, P(u_R | q_R, g): "torque" compares the robot's torque with
    # the nominal law's toward g (Gaussian of width belief_sigma; reads NoSafety only, kept for the
    # archived scenes); "motion" is Boltzmann-rational in what the action does, exp(β · the speed at
    # which the robot's end effector, after the action, closes on g), and reads any controller
    inference: str = "torque"
    belief_sigma: float = 2.0  # N·m: width of the Gaussian likelihood ("torque")
    belief_beta: float = 10.0  # s/m: Boltzmann rationality β ("motion"): 1 nat per 0.1 m/s of progress
    belief_floor: float = 0.01  # mixed in each step so a robot's change of goal can be noticed
    switch_threshold: float = 0.3  # the paper's: switch if the robot's likeliest goal has p > 0.3
    # the largest torque per joint the human uses by choice (a comfortable effort, noise included);
    # None: its arm's whole torque box. The physics and Robust-RA's adversary keep the whole box.
    effort_limit: tuple[float, float] | None = None

    def __post_init__(self):
        if self.inference not in ("torque", "motion"):
            raise ValueError(f"HumanConfig.inference must be 'torque' or 'motion', got {self.inference!r}")
        if not (math.isfinite(self.belief_beta) and self.belief_beta > 0):
            raise ValueError(f"HumanConfig.belief_beta must be a finite number > 0 (s/m), got {self.belief_beta}")
        e = self.effort_limit
        if e is not None and not (len(e) == 2 and all(math.isfinite(v) and v > 0 for v in e)):
            raise ValueError(f"effort_limit must be None or two positive torques (N·m), got {e}")


@dataclass(frozen=True)
class SceneConfig:
    """Two 2-link arms facing each other across a table, four objects between them."""

    # Viscous drives (M q̈ + C q̇ + b q̇ = u) on 20 kg links: a held torque τ settles near joint speed
    # τ/b, so the torque boxes bound speed, and the robot has the larger control authority (paper
    # Sec. V): 20 N·m at b = 10 gives it about 2 rad/s, the human's 10 N·m at b = 10 about 1 rad/s.
    # Other drives are named scenes below (SCENES); what each measured is in docs/research-log.md.
    robot: ArmParams = ArmParams(
        base=(0.0, 0.0),
        base_angle=0.0,
        torque_limit=(20.0, 20.0),
        link_masses=(20.0, 20.0),
        joint_friction=(10.0, 10.0),
    )
    human: ArmParams = ArmParams(
        base=(0.0, 0.9),
        base_angle=math.pi,
        torque_limit=(10.0, 10.0),
        link_masses=(20.0, 20.0),
        joint_friction=(10.0, 10.0),
    )
    objects: tuple[tuple[float, float], ...] = ((-0.27, 0.45), (-0.09, 0.45), (0.09, 0.45), (0.27, 0.45))
    object_classes: tuple[int, ...] = (MUG, BOTTLE, MUG, BOTTLE)
    target_radius: float = 0.05  # m: the robot completes when its end effector is this close
    dt: float = 0.1  # s: control period
    substeps: int = 8  # RK4 physics steps per control period (energy drift < 1e-3 over 10 s at 3 rad/s)
    episode_time: float = 15.0  # s
    robot_gains: PDGains = PDGains(kp=4.0, kd=4.0)  # the nominal (NoSafety) controller
    human_model: HumanConfig = HumanConfig()
    # initial conditions: shoulder angle range in each arm's base frame, elbow range, clearance
    init_shoulder: tuple[float, float] = (0.15, math.pi - 0.15)
    init_elbow: tuple[float, float] = (-2.4, 2.4)
    init_clearance: float = 0.05  # m between the arms' capsules at t = 0
    init_max_depth: float = 0.3  # m: elbow and end effector start at most this far into the table
    # s: the human's head start, drawn uniformly per trial: before t = 0 it reaches toward its goal
    # for that long (its own law, its chosen effort) while the robot holds still, so it is already in
    # motion when the trial starts. (0, 0): both arms start at rest.
    init_human_lead: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        lo, hi = self.init_human_lead
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
            raise ValueError(
                f"SceneConfig.init_human_lead must be a range 0 <= low <= high (s), got {self.init_human_lead}"
            )

    @property
    def steps(self) -> int:
        return int(round(self.episode_time / self.dt))

    @property
    def n_objects(self) -> int:
        return len(self.objects)

    def to_dict(self) -> dict:
        return asdict(self)


def fast_robot_scene(robot_speed: float = 2.0) -> SceneConfig:
    """The default scene with the robot's top joint speed set to `robot_speed` rad/s (its damping
    b = 20 N·m / robot_speed); the human's stays 1 rad/s. 2.0 is `SceneConfig()` itself."""
    if not (math.isfinite(robot_speed) and robot_speed > 0):
        raise ValueError(f"robot_speed must be a positive number of rad/s, got {robot_speed}")
    base = SceneConfig()
    b = tuple(t / robot_speed for t in base.robot.torque_limit)  # per joint: top speed τ_max / b
    return replace(base, robot=replace(base.robot, joint_friction=cast("tuple[float, float]", b)))  # two joints


def viscous_drive_scene() -> SceneConfig:
    """Equal authority: the robot's drives as damped as its torque is large (b = 20), so both arms
    top out near 1 rad/s, and the inferred bounds bind (docs/research-log.md). RK4 at 8 substeps is
    stable here (h·b·λ_max(M⁻¹) ≈ 1.6 < 2.78)."""
    return fast_robot_scene(robot_speed=1.0)


def capable_human_scene(human_box: float = 18.0) -> SceneConfig:
    """The default scene with a human who could move faster than it does: its arm's torque box is
    ±`human_box` N·m (18: about 1.8 rad/s, still below the robot's 2), but it reaches with at most
    10 N·m (about 1 rad/s, exactly the default human's motion). Robust-RA must guard against the
    whole box, the predictors learn the typical effort: the paper's premise that a best-effort
    adversary is far too pessimistic (Sec. IV), which the default scene lacks (its human already
    uses its whole box)."""
    base = SceneConfig()
    effort = base.human.torque_limit  # the default human's whole box, the effort it keeps here
    if not (math.isfinite(human_box) and human_box >= max(effort)):
        raise ValueError(f"human_box must be a torque of at least the {max(effort):g} N·m effort, got {human_box}")
    return replace(
        base,
        human=replace(base.human, torque_limit=(human_box, human_box)),
        human_model=replace(base.human_model, effort_limit=effort),
    )


def contested_scene(human_box: float = 14.0, lead: tuple[float, float] = (0.5, 2.0)) -> SceneConfig:
    """A contest for the robot to win: the capable human (arm box ±`human_box` N·m, a
    chosen effort of 10 N·m) is already reaching toward its goal when the trial starts, for a head
    start drawn from `lead` seconds, and it reads the robot's goal from its motion (any controller,
    `HumanConfig.inference = "motion"`). The robot's direct reach then meets a moving human, the
    worst case (the whole box) is faster than the person, and influence has something to change."""
    base = capable_human_scene(human_box)
    return replace(base, init_human_lead=lead, human_model=replace(base.human_model, inference="motion"))


def contested_wide_scene(near: bool = False) -> SceneConfig:
    """`contested_scene()` with the objects 0.30 m apart instead of 0.18 m (a fast reach toward one
    is not read as a reach toward its neighbour), and with `near` the human's base at 0.8 m and the
    objects midway at 0.40 m (closer quarters, where forearms cross in transit)."""
    base = contested_scene()
    y = 0.40 if near else 0.45
    objects = tuple((x, y) for x in (-0.45, -0.15, 0.15, 0.45))
    human = replace(base.human, base=(0.0, 0.8)) if near else base.human
    return replace(base, objects=objects, human=human)


def far_human_scene() -> SceneConfig:
    """Equal authority (the viscous scene's drives, both arms ~1 rad/s) with the human's base moved
    from 0.9 m to 1.05 m across the table: its 0.7 m arm still reaches every object but no longer
    the robot's base, so the robot has a place to wait that no human can reach, which no other
    scene has (measured with experiments/wait_then_go_check.py; docs/research-log.md)."""
    base = viscous_drive_scene()
    return replace(base, human=replace(base.human, base=(0.0, 1.05)))


def speed_limited_scene() -> SceneConfig:
    """The earlier default: 5 kg frictionless links whose joints are speed-limited to 1 rad/s on both
    arms (a collaborative robot's drives; a person reaching at a deliberate pace), so neither can
    outrun the other. What it measured (the bounds hardly bind there) is in docs/research-log.md."""
    base = SceneConfig()
    arms = {
        name: replace(
            getattr(base, name), link_masses=(5.0, 5.0), joint_friction=(0.0, 0.0), max_joint_speed=(1.0, 1.0)
        )
        for name in ("robot", "human")
    }
    return replace(base, **arms)


# Options added to the scene after artefacts were first saved, each with the value that reproduces
# the behaviour from before it existed: a saved config without one is read with this value (not
# with today's default, which may differ).
ADDED_OPTIONS = {
    "robot": {"joint_friction": (0.0, 0.0)},
    "human": {"joint_friction": (0.0, 0.0)},
    "init_human_lead": (0.0, 0.0),
    "human_model": {"effort_limit": None, "inference": "torque", "belief_beta": 10.0},
}

# named scenes for the commands that take --scene; "fast-robot" (SceneConfig()) is the default everywhere
SCENES = {
    "fast-robot": SceneConfig,
    "speed-limited": speed_limited_scene,
    "viscous": viscous_drive_scene,
    "fast-robot-1.4": lambda: fast_robot_scene(robot_speed=1.4),
    "capable-human": capable_human_scene,
    "capable-human-14": lambda: capable_human_scene(human_box=14.0),
    "far-human": far_human_scene,
    "contested": contested_scene,
    "contested-18": lambda: contested_scene(human_box=18.0),
    "contested-short-lead": lambda: contested_scene(lead=(0.0, 1.0)),
    "contested-wide": contested_wide_scene,
    "contested-wide-near": lambda: contested_wide_scene(near=True),
}
DEFAULT_SCENE = "fast-robot"


def scene_config(name: str) -> SceneConfig:
    """The named scene's config, with a clear error for an unknown name."""
    if name not in SCENES:
        raise ValueError(f"unknown scene {name!r}; choose from {', '.join(SCENES)}")
    return SCENES[name]()
