"""The paper's tabletop setting (Sec. V) in one place: arms, objects, timing, humans, gains.

Every artefact (dataset, predictor, policy, table) saves `asdict(SceneConfig())` beside it, and a
loader compares it against the scene it is used with.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

from safefilters.arm import ArmParams
from safefilters.computed_torque import PDGains

MUG, BOTTLE = 0, 1
CLASS_NAMES = ("mug", "bottle")


@dataclass(frozen=True)
class HumanConfig:
    """The simulated human (DESIGN.md Sec. 4)."""

    gains: PDGains = PDGains(kp=6.0, kd=4.9)  # a little quicker than the robot's nominal law
    torque_noise_std: float = 1.0  # N·m, Gaussian, per joint and step
    belief_sigma: float = 2.0  # N·m: width of the Gaussian likelihood P(u_R | q_R, g)
    belief_floor: float = 0.01  # mixed in each step so a robot's change of goal can be noticed
    switch_threshold: float = 0.3  # the paper's: switch if the robot's likeliest goal has p > 0.3


@dataclass(frozen=True)
class SceneConfig:
    """Two 2-link arms facing each other across a table, four objects between them."""

    # Both arms' joints are speed-limited to 1 rad/s (a collaborative robot's drives; a person's
    # reaching at a deliberate pace), so neither can outrun the other: the robot's time-optimal
    # reach takes about 1.2 s, and against a faster person (3 rad/s, measured) no object can be
    # reached robustly at all, while an unlimited 20 N·m robot reached any in 0.35 s unopposed.
    # `viscous_drive_scene()` is the measured alternative (see there and the README).
    robot: ArmParams = ArmParams(base=(0.0, 0.0), base_angle=0.0, torque_limit=(20.0, 20.0),
                                 max_joint_speed=(1.0, 1.0))
    human: ArmParams = ArmParams(base=(0.0, 0.9), base_angle=math.pi, torque_limit=(10.0, 10.0),
                                 max_joint_speed=(1.0, 1.0))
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

    @property
    def steps(self) -> int:
        return int(round(self.episode_time / self.dt))

    @property
    def n_objects(self) -> int:
        return len(self.objects)

    def to_dict(self) -> dict:
        return asdict(self)


def viscous_drive_scene() -> SceneConfig:
    """The alternative scene: viscous drives on 20 kg links (b = 20 N·m·s/rad robot, 10 human) and
    no hard speed limit, so a held torque τ settles near joint speed τ/b (about 1 rad/s at either
    arm's largest torque) and a torque box bounds the human's speed. On the default scene the
    inferred bounds hardly bind (paper_results/diagnostics/bound_binding.md); here they do
    (bound_binding_viscous.md), yet the policies retrained on it were no faster and collided more
    (paper_results/viscous/). RK4 at 8 substeps is stable here (h·b·λ_max(M⁻¹) ≈ 1.6 < 2.78);
    10 kg links at b = 20 diverge."""
    base = SceneConfig()
    return replace(base,
                   robot=replace(base.robot, link_masses=(20.0, 20.0), max_joint_speed=None, joint_friction=(20.0, 20.0)),
                   human=replace(base.human, link_masses=(20.0, 20.0), max_joint_speed=None, joint_friction=(10.0, 10.0)))


def fast_robot_scene() -> SceneConfig:
    """The viscous scene with the paper's asymmetry made real: "the robot has larger control
    authority than the human" (Sec. V). The robot's drives have half the damping (b = 10), so its
    largest torque (20 N·m) settles near 2 rad/s, twice the human's (10 N·m at b = 10); the
    torque boxes stay the paper's, and a torque box still bounds the human's speed."""
    base = viscous_drive_scene()
    return replace(base, robot=replace(base.robot, joint_friction=(10.0, 10.0)))


# Options added to the scene after artefacts were first saved, each with the value that reproduces
# the behaviour from before it existed: a saved config without one is read with this value (not
# with today's default, which may differ).
ADDED_OPTIONS = {"robot": {"joint_friction": (0.0, 0.0)}, "human": {"joint_friction": (0.0, 0.0)}}

# named scenes for the commands that take --scene; "speed-limited" (SceneConfig()) is the default everywhere
SCENES = {"speed-limited": SceneConfig, "viscous": viscous_drive_scene, "fast-robot": fast_robot_scene}
DEFAULT_SCENE = "speed-limited"


def scene_config(name: str) -> SceneConfig:
    """The named scene's config, with a clear error for an unknown name."""
    if name not in SCENES:
        raise ValueError(f"unknown scene {name!r}; choose from {', '.join(SCENES)}")
    return SCENES[name]()
