"""Multi-arm interaction data (paper Sec. V, "Multi-Arm Interaction Data Generation"), batched.

`generate_interactions` rolls out N trajectories in one batch. Each starts from a random
collision-free rest configuration of both arms (`Scene.sample_initial_states`), a random human
goal and a random robot goal. Every control step (0.1 s):

- the robot applies the nominal law (`torch_computed_torque` with `SceneConfig.robot_gains`, the
  one definition NoSafety and `nominal_plan` use) toward its current goal, or, per trajectory, another
  controller of `DataConfig.robot_mix` (the nominal law with stiffer gains up to near time-optimal,
  the straight-line reacher, SSA around the nominal law), so that the data hold the speeds the
  learned policies deploy at (`DEPLOYMENT_MIX`); with probability
  `robot_goal_hazard` per step its goal is re-drawn uniformly among the *other* objects, so the
  robot's future plans vary within a trajectory (and the human has something to react to);
- the human is `SimulatedHuman(kind="influenceable")`: it acts, the scene steps, and it then
  Bayes-updates its belief with the robot's torque and may switch goal (the paper's rule).

Contact: the scene has no contact physics (links pass through each other), and the rollouts
continue through contact. That is a dataset of *behaviour*, not of safe trajectories; the file
records `collision` per state so a user can filter. With the defaults (robot ignoring the human)
the arms touch at some time in about 87% of trajectories and in about 16% of all states (`summary`).

Time line. A trajectory has `episode_steps` = 150 labelled steps (15 s) plus a tail of
`plan_steps - pred_steps` = 10 steps (1 s) that is only there so that every prediction point has
the robot's full 2 s future: prediction points are t = 0 .. 139 (the paper discounts the last 1 s,
giving 140 points per trajectory, 14,000 for 100 trajectories). At point t the predictors see the
1 s history t-9 .. t (padded with the first state before t = 0: both arms start at rest), predict
the human's end effector at t+1 .. t+10 and its torques at t .. t+9, and the CBP is conditioned on
the robot's *actual* end effector at t+1 .. t+20 (what it really did, goal changes included: that
is what makes the CBP conditional; at deployment the plan is `NominalPlan` (`nominal_plan` in
torch), which is the same law without a goal change).

Interactive mask (paper Sec. VI-B): `human_goal[:, t]` is the goal the human acts on at step t;
the goal "changes at t" when human_goal[t] != human_goal[t-1]; step t is interactive when the goal
changes at t-1, t or t+1 (this step and the directly adjacent ones).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from safefilters.computed_torque import torch_computed_torque
from safefilters.interface import check_number

from .config import ADDED_OPTIONS
from .humans import SimulatedHuman, check_human_kind
from .rollout import rollout
from .scene import Scene

Tensor = torch.Tensor
DATA_FORMAT = "slide-interaction-data/1"
ARRAY_KEYS = (
    "state",
    "robot_ee",
    "human_ee",
    "robot_torque",
    "human_torque",
    "human_goal",
    "robot_goal",
    "interactive",
    "collision",
)


@dataclass(frozen=True)
class DataConfig:
    """How a dataset was generated (saved beside it)."""

    trajectories: int = 3000
    seed: int = 0
    human_kind: str = "influenceable"
    robot_goal_hazard: float = 0.04  # per-step probability that the robot re-draws its goal
    history_steps: int = 10  # 1 s of history
    pred_steps: int = 10  # 1 s prediction horizon
    plan_steps: int = 20  # 2 s robot plan (CBP input)
    # (controller, weight) pairs; each trajectory's robot is one of them, drawn with these weights from
    # its own generator (seed + 2), so the default mix leaves the nominal-only stream unchanged
    robot_mix: tuple[tuple[str, float], ...] = (("nominal", 1.0),)

    def __post_init__(self):
        for name in ("trajectories", "history_steps", "pred_steps", "plan_steps"):
            _check_int(f"DataConfig.{name}", getattr(self, name), 1)
        _check_int("DataConfig.seed", self.seed, 0, 2**63 - 1)
        check_number("DataConfig.robot_goal_hazard", self.robot_goal_hazard, 0.0, high=1.0)
        check_human_kind(self.human_kind)
        if self.plan_steps < self.pred_steps:
            raise ValueError(f"DataConfig.plan_steps ({self.plan_steps}) must be >= pred_steps ({self.pred_steps})")
        if not self.robot_mix:
            raise ValueError("DataConfig.robot_mix needs at least one (controller, weight) pair")
        for name, w in self.robot_mix:
            if name not in ROBOT_CONTROLLERS:
                raise ValueError(f"unknown data controller {name!r}; choose from {', '.join(ROBOT_CONTROLLERS)}")
            if not (w >= 0 and w < float("inf")):
                raise ValueError(f"robot_mix weight of {name} must be a finite number >= 0, got {w}")
        if sum(w for _, w in self.robot_mix) <= 0:
            raise ValueError("robot_mix weights sum to zero")

    def to_dict(self) -> dict:
        return asdict(self)


def _check_int(name: str, value, low: int, high: int | None = None) -> None:
    """A ValueError naming `name` unless value is an int (not a bool) in [low, high]."""
    ok = isinstance(value, int) and not isinstance(value, bool) and value >= low and (high is None or value <= high)
    if not ok:
        raise ValueError(
            f"{name} must be an integer >= {low}{'' if high is None else f' and <= {high}'}, got {value!r}"
        )


# the robots a dataset can hold: name -> (scene, state (B, 8), goal positions (B, 2)) -> torques (B, 2)
def _nominal(scale: float):
    def law(scene: Scene, x: Tensor, target: Tensor) -> Tensor:
        from safefilters.computed_torque import PDGains

        g = scene.config.robot_gains
        gains = PDGains(kp=g.kp * scale, kd=g.kd * scale**0.5, damping=g.damping, joint_damping=g.joint_damping)
        return torch_computed_torque(scene.config.robot, gains, x[:, :4], target)

    return law


def _straight(speed: float):
    def law(scene: Scene, x: Tensor, target: Tensor) -> Tensor:
        from .reachers import StraightLineConfig, straight_line_torque

        return straight_line_torque(scene.config.robot, StraightLineConfig(speed=speed), x[:, :4], target)

    return law


_SSA_FILTERS: dict = {}  # one SSA filter per scene config, built on first use


def _ssa(scene: Scene, x: Tensor, target: Tensor) -> Tensor:
    from safefilters.ssa import SSAConfig, SSAFilter

    c = scene.config
    filt = _SSA_FILTERS.get(c)
    if filt is None:
        filt = _SSA_FILTERS[c] = SSAFilter(
            c.robot, c.human, SSAConfig(index_backend="torch"), (0, 1, 2, 3), (4, 5, 6, 7)
        )
    nominal = torch_computed_torque(c.robot, c.robot_gains, x[:, :4], target)
    u, _ = filt.filter(x.numpy(), nominal.numpy())
    return torch.as_tensor(u, dtype=x.dtype)


ROBOT_CONTROLLERS = {
    "nominal": _nominal(1.0),
    "nominal-x4": _nominal(4.0),
    "nominal-x16": _nominal(16.0),
    "straight-line": _straight(0.6),
    "straight-line-fast": _straight(1.0),
    "ssa": _ssa,
}
# robots moving as the learned policies deploy (end-effector speeds up to ~1 m/s) beside the nominal one
DEPLOYMENT_MIX = (
    ("nominal", 0.3),
    ("nominal-x4", 0.15),
    ("nominal-x16", 0.15),
    ("straight-line", 0.2),
    ("straight-line-fast", 0.1),
    ("ssa", 0.1),
)


def interactive_mask(human_goal: Tensor) -> Tensor:
    """(N, T) goals -> (N, T) bool: the goal changes at this step or a directly adjacent one."""
    changed = torch.zeros_like(human_goal, dtype=torch.bool)
    changed[:, 1:] = human_goal[:, 1:] != human_goal[:, :-1]
    mask = changed.clone()
    mask[:, 1:] |= changed[:, :-1]
    mask[:, :-1] |= changed[:, 1:]
    return mask


def _robot_controllers(cfg: DataConfig, n: int) -> tuple[list[str], Tensor]:
    """The names in `cfg.robot_mix` and which of them drives each of the n trajectories (drawn by its weights)."""
    names = [name for name, _ in cfg.robot_mix]
    if len(names) == 1:
        return names, torch.zeros(n, dtype=torch.long)
    weights = torch.tensor([w for _, w in cfg.robot_mix], dtype=torch.float64)
    return names, torch.multinomial(
        weights, n, replacement=True, generator=torch.Generator().manual_seed(int(cfg.seed) + 2)
    )


class _Interactions:
    """The batch's rollout step (each robot's controller toward its goal, the simulated human, the
    robot's goal re-draws) and what it records per step: torques and both goals."""

    def __init__(self, scene: Scene, cfg: DataConfig, gen: torch.Generator, robot_goal: Tensor, human: SimulatedHuman):
        self.scene, self.cfg, self.gen, self.robot_goal, self.human = scene, cfg, gen, robot_goal, human
        self.names, self.who = _robot_controllers(cfg, robot_goal.shape[0])
        self.u_rs: list[Tensor] = []  # per step: robot and human torques, human and robot goals
        self.u_hs: list[Tensor] = []
        self.h_goals: list[Tensor] = []
        self.r_goals: list[Tensor] = []

    def step(self, k: int, x: Tensor, active: Tensor) -> Tensor:
        scene, names, who, robot_goal = self.scene, self.names, self.who, self.robot_goal
        n, g = robot_goal.shape[0], scene.config.n_objects
        target = scene.objects[robot_goal]
        u_r = ROBOT_CONTROLLERS[names[0]](scene, x, target)
        for i, name in enumerate(names[1:], start=1):
            rows = who == i
            if rows.any():
                u_r[rows] = ROBOT_CONTROLLERS[name](scene, x[rows], target[rows])
        u_h = self.human.act(x)
        self.h_goals.append(self.human.goal.clone())
        self.r_goals.append(robot_goal.clone())
        x_next = scene.step(x, u_r, u_h)
        self.human.observe(x, u_r, x_next=x_next)
        # the robot re-draws its goal (among the other objects) with a small hazard per step
        redraw = torch.rand(n, generator=self.gen, dtype=torch.float64) < self.cfg.robot_goal_hazard
        offset = torch.randint(1, g, (n,), generator=self.gen)
        self.robot_goal = torch.where(redraw, (robot_goal + offset) % g, robot_goal)
        self.u_rs.append(u_r)
        self.u_hs.append(u_h.clamp(scene.human_low, scene.human_high))
        return x_next


def generate_interactions(scene: Scene, cfg: DataConfig, progress: bool = False) -> dict:
    """Roll out `cfg.trajectories` interactions in one batch; return the dataset dict (see module doc)."""
    c = scene.config  # cfg checked its fields when it was made (DataConfig.__post_init__)
    n, g = cfg.trajectories, c.n_objects
    steps = c.steps + cfg.plan_steps - cfg.pred_steps
    gen = torch.Generator().manual_seed(int(cfg.seed))
    x, human_goal0 = scene.sample_starts(n, gen)
    robot_goal = torch.randint(g, (n,), generator=gen)
    human = SimulatedHuman(scene, cfg.human_kind, human_goal0, torch.Generator().manual_seed(int(cfg.seed) + 1))
    run = _Interactions(scene, cfg, gen, robot_goal, human)
    states = [x]
    ticks = range(steps)
    if progress:
        from tqdm import tqdm

        ticks = tqdm(ticks, desc="rollouts", leave=False)
    rollout(x, steps, run.step, record=lambda k, x_k: states.append(x_k), ticks=ticks)  # a fixed horizon: no events

    state = torch.stack(states, 1)  # (N, T+1, 8)
    flat = state.reshape(-1, 8)
    r_ee, h_ee = scene.end_effectors(flat)
    human_goal = torch.stack(run.h_goals, 1)
    return {
        "format": DATA_FORMAT,
        "scene_config": c.to_dict(),
        "data_config": cfg.to_dict(),
        "episode_steps": c.steps,
        "state": state,
        "robot_ee": r_ee.view(n, steps + 1, 2).float(),
        "human_ee": h_ee.view(n, steps + 1, 2).float(),
        "robot_torque": torch.stack(run.u_rs, 1).float(),
        "human_torque": torch.stack(run.u_hs, 1).float(),
        "human_goal": human_goal,
        "robot_goal": torch.stack(run.r_goals, 1),
        "interactive": interactive_mask(human_goal),
        "collision": (scene.failure_margin(flat) > 0).view(n, steps + 1),
        "robot_controller": run.who,  # index into data_config.robot_mix, per trajectory
    }


def prediction_points(data: dict) -> int:
    """Number of prediction points per trajectory (the labelled steps minus the horizon)."""
    return int(data["episode_steps"]) - int(data["data_config"]["pred_steps"])


def summary(data: dict) -> dict:
    """Counts a user wants to see after generating a dataset."""
    p = prediction_points(data)
    inter = data["interactive"][:, :p]
    changed = (data["human_goal"][:, 1:] != data["human_goal"][:, :-1])[:, : int(data["episode_steps"]) - 1]
    r_changed = (data["robot_goal"][:, 1:] != data["robot_goal"][:, :-1])[:, : int(data["episode_steps"]) - 1]
    coll = data["collision"][:, : int(data["episode_steps"]) + 1]
    return {
        "trajectories": int(data["state"].shape[0]),
        "points": int(inter.numel()),
        "interactive_points": int(inter.sum()),
        "interactive_share": float(inter.float().mean()),
        "human_goal_changes_per_trajectory": float(changed.sum(1).float().mean()),
        "robot_goal_changes_per_trajectory": float(r_changed.sum(1).float().mean()),
        "trajectories_with_contact": float(coll.any(1).float().mean()),
        "states_in_contact": float(coll.float().mean()),
        **{f"robot_ee_speed_p{q}": v for q, v in zip((1, 50, 99), ee_speed_percentiles(data, (1, 50, 99)))},
    }


def ee_speeds(data: dict) -> Tensor:
    """The robot's end-effector speed (m/s) at every labelled step, over one control period, flat."""
    ee = data["robot_ee"][:, : int(data["episode_steps"]) + 1].double()
    dt = float(data["scene_config"]["dt"])
    return ((ee[:, 1:] - ee[:, :-1]).norm(dim=-1) / dt).flatten()


def ee_speed_percentiles(data: dict, qs=(1, 50, 99)) -> list[float]:
    """Percentiles of `ee_speeds` (m/s): where a deployed robot's speeds must lie to be in the data."""
    s = ee_speeds(data)
    return [
        float(v)
        for v in torch.quantile(
            s[torch.randperm(s.numel(), generator=torch.Generator().manual_seed(0))[:1_000_000]],
            torch.tensor([q / 100 for q in qs], dtype=s.dtype),
        )
    ]


# --- files --------------------------------------------------------------------------------------

from .io import ArtifactError, atomic_torch_save  # noqa: E402


def save_dataset(data: dict, path: str | os.PathLike) -> None:
    atomic_torch_save(data, path)


def _normalise(d: dict) -> dict:
    return json.loads(json.dumps(d))


def config_differences(saved: dict, current: dict, prefix: str = "", added: dict | None = None) -> list[str]:
    """Keys (dotted) where two config dicts differ, e.g. ['substeps: 5 != 8'].

    `added` holds options added after `saved` was written, each with its value from before it
    existed (e.g. `slide.config.ADDED_OPTIONS`): a key missing from `saved` counts as that value.
    """
    a, b = _normalise(saved), _normalise(current)
    d = _normalise(added) if added is not None else {}
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k, d.get(k, "<missing>")), b.get(k, "<missing>")
        if isinstance(va, dict) and isinstance(vb, dict):
            out += config_differences(va, vb, f"{prefix}{k}.", d.get(k) if isinstance(d.get(k), dict) else None)
        elif va != vb:
            out.append(f"{prefix}{k}: saved {va} != current {vb}")
    return out


def safe_torch_load(path: str | os.PathLike, what: str, how: str) -> dict:
    """torch.load a dict; a missing file raises FileNotFoundError, an empty or unreadable one (or one
    not holding a dict) an ArtifactError, each naming it and `how` to make it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path} not found; produce it with `{how}`")
    if path.stat().st_size == 0:
        raise ArtifactError(f"{what} {path} is empty (0 bytes: an interrupted write?); regenerate it with `{how}`")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, bad pickle, ...: torch raises many kinds
        raise ArtifactError(
            f"{what} {path} is unreadable (truncated or not a torch file: "
            f"{type(e).__name__}); regenerate it with `{how}`"
        ) from None
    if not isinstance(obj, dict):
        raise ArtifactError(f"{what} {path} does not hold a dict; regenerate it with `{how}`")
    return obj


def check_scene_config(obj: dict, scene: Scene, path, what: str, how: str) -> None:
    saved = obj.get("scene_config")
    if not isinstance(saved, dict):
        raise ArtifactError(f"{what} {path} has no scene_config; regenerate it with `{how}`")
    diff = config_differences(saved, scene.config.to_dict(), added=ADDED_OPTIONS)
    if diff:
        raise ArtifactError(
            f"{what} {path} was made for a different scene ({'; '.join(diff[:4])}"
            f"{'; ...' if len(diff) > 4 else ''}); use one made for this scene (commands that load "
            f"it take --scene NAME, and train-policy --predictors DIR) or regenerate it with `{how}`"
        )


def data_command(path, trajectories: int | None = None, seed: int | None = None) -> str:
    d = DataConfig()
    return (
        f"slide data --trajectories {d.trajectories if trajectories is None else trajectories} "
        f"--seed {d.seed if seed is None else seed} --out {path}"
    )


def load_dataset(path: str | os.PathLike, scene: Scene | None = None) -> dict:
    """Load a dataset written by `save_dataset`, checking its format and (if given) the scene."""
    how = data_command(path)
    data = safe_torch_load(path, "interaction dataset", how)
    parts_ok = all(isinstance(data.get(k), torch.Tensor) for k in ARRAY_KEYS) and isinstance(
        data.get("data_config"), dict
    )
    if data.get("format") != DATA_FORMAT or not parts_ok:
        raise ArtifactError(f"interaction dataset {path} is not a {DATA_FORMAT} file; regenerate it with `{how}`")
    dc = data["data_config"]
    how = data_command(path, dc.get("trajectories"), dc.get("seed"))
    if scene is not None:
        check_scene_config(data, scene, path, "interaction dataset", how)
    return data
