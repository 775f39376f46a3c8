"""Batched closed-loop evaluation: every trial of every method in one batch, paired by seed.

A trial starts from a random collision-free rest configuration of both arms and a random initial
human goal, and ends at a collision (g > 0), when the robot's end effector reaches any object
(l <= 0), or at the time limit. All methods see the same initial conditions and the same human
noise stream for a given seed, so the rows of a table are paired comparisons.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch

from comparisons.progress import progress_steps
from slide.humans import SimulatedHuman, check_human_kind
from slide.rollout import rollout
from slide.scene import Scene

# Working memory of one closed-loop trial, in copies of its state (8 float64 joint angles and speeds):
# the state, the human's belief and goal, the controller's and the game's per-trial tensors and the
# outcome arrays. Peak resident memory measured per added trial: NoSafety 3.4 KiB (100 -> 4,000
# trials), SLIDE 7.0 KiB (100 -> 2,000), so 128 copies (8 KiB) bound both; a count that cannot fit
# is refused up front instead of failing in an allocation.
TRIAL_STATE_COPIES = 128
TRIAL_BYTES = TRIAL_STATE_COPIES * 8 * 8


def check_trial_count(flag: str, trials: int, batches: int = 1) -> None:
    """Refuse, before any work, a trial count whose closed loop would not fit in memory (more than a
    quarter of the machine's; `batches` of them held at once)."""
    from slide.checks import check_fits_memory

    check_fits_memory(flag, trials, batches * TRIAL_BYTES)


@dataclass
class Trials:
    """Initial conditions of a batch of trials, drawn once per seed before any method acts."""

    states: torch.Tensor  # (B, 8)
    human_goals: torch.Tensor  # (B,)
    seed: int

    @classmethod
    def sample(cls, scene: Scene, trials: int, seed: int) -> Trials:
        if not isinstance(trials, (int, np.integer)) or trials <= 0:
            raise ValueError(f"trials must be a positive integer, got {trials!r}")
        gen = torch.Generator().manual_seed(int(seed))
        states, goals = scene.sample_starts(int(trials), gen)
        return cls(states, goals, int(seed))


@dataclass
class Outcomes:
    """Per-trial results of one method."""

    collision: np.ndarray  # (B,) bool
    completion: np.ndarray  # (B,) bool
    end_step: np.ndarray  # (B,) int: control steps until the trial ended
    human_switches: np.ndarray  # (B,) int: goal changes of the human
    interventions: np.ndarray | None = None  # (B,) int: steps where a filter intervened
    trajectory: dict[str, np.ndarray] = field(default_factory=dict)
    fallbacks: np.ndarray | None = None  # (B,) int: steps where a filter's fallback produced the action

    def describe(self, k: int, dt: float) -> str:
        """Trial k's end in words: "collision at 1.2 s", "reached at 3.4 s" or "timeout"."""
        if self.collision[k]:
            return f"collision at {self.end_step[k] * dt:.1f} s"
        if self.completion[k]:
            return f"reached at {self.end_step[k] * dt:.1f} s"
        return "timeout"

    def summary(self, dt: float) -> dict[str, float]:
        """Rates as fractions, completion times in seconds over completed trials."""
        n = self.collision.size
        times = self.end_step[self.completion] * dt
        return {
            "collision_rate": float(self.collision.sum() / n),
            "completion_rate": float(self.completion.sum() / n),
            "timeout_rate": float((~self.collision & ~self.completion).sum() / n),
            "completion_time_mean": float(times.mean()) if times.size else float("nan"),
            "completion_time_std": float(times.std()) if times.size else float("nan"),
        }


def scene_margins(scene: Scene):
    """x -> (failure margin, target margin) of the scene's joint states (the closed loop's events)."""
    return lambda x: (scene.failure_margin(x), scene.target_margin(x))


class RunningRows:
    """One closed-loop step's work for the trials still running only: a trial that has ended keeps its
    state (`slide.rollout` freezes it) and its action and events are not read, so the scene's step and
    margins are not computed for it, nor the action of a `rowwise` controller (one that computes each
    row from that row alone and keeps nothing between calls: `comparisons.methods.ROWWISE`). That
    arithmetic is row by row, so a running trial's numbers are those of the whole batch. Other
    controllers and the human see every row (their batched networks and noise draws are the whole
    batch's); an ended trial's action from a rowwise controller is zero."""

    def __init__(self, scene: Scene):
        self.scene, self.n = scene, 0
        self.rows: torch.Tensor | None = None  # the running trials' indices; None while all run

    def start(self, active: torch.Tensor) -> None:
        """This step's running trials: the rollout's mask, which its margins then read."""
        self.n = active.shape[0]
        self.rows = None if bool(active.all()) else active.nonzero().squeeze(1)

    def control(self, controller, x: torch.Tensor) -> tuple[torch.Tensor, Any]:
        """The robot's torques (B, 2) and the controller's report (None, or intervened and
        fallback_used per row, False for an ended trial)."""
        rows = self.rows if getattr(controller, "rowwise", False) else None
        if rows is None:
            u = torch.as_tensor(np.asarray(controller(x.numpy()), dtype=float))
            return u, getattr(controller, "last_report", None)
        u_rows = torch.as_tensor(np.asarray(controller(x[rows].numpy()), dtype=float))
        u = torch.zeros((self.n, *u_rows.shape[1:]), dtype=u_rows.dtype).index_copy_(0, rows, u_rows)
        report = getattr(controller, "last_report", None)
        if report is None:
            return u, None
        flags = {}
        for name in ("intervened", "fallback_used"):
            flags[name] = np.zeros(self.n, dtype=bool)
            flags[name][rows.numpy()] = np.asarray(getattr(report, name), dtype=bool)
        return u, SimpleNamespace(**flags)

    def step(self, x: torch.Tensor, u_robot: torch.Tensor, u_human: torch.Tensor) -> torch.Tensor:
        if self.rows is None:
            return self.scene.step(x, u_robot, u_human)
        rows = self.rows
        return x.index_copy(0, rows, self.scene.step(x[rows], u_robot[rows], u_human[rows]))

    def margins(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(failure, target) margins; an ended trial's are 0 and 1 (never read: `episode_events` masks them)."""
        if self.rows is None:
            return self.scene.failure_margin(x), self.scene.target_margin(x)
        rows = self.rows
        g, l = self.scene.failure_margin(x[rows]), self.scene.target_margin(x[rows])
        failure = torch.zeros(x.shape[0], dtype=g.dtype).index_copy_(0, rows, g)
        return failure, torch.ones(x.shape[0], dtype=l.dtype).index_copy_(0, rows, l)


def run_closed_loop(
    scene: Scene,
    controller,
    human_kind: str,
    trials: Trials,
    record: bool = False,
    progress: bool | None = None,
    desc: str = "",
    on_step=None,
) -> Outcomes:
    """Roll out `controller` (numpy state batch -> robot torques) against a batch of humans, through the
    rollout engine (slide.rollout).

    `on_step(k, x, u_robot, u_human, active)`, if given, sees every control step before the scene
    advances (for diagnostics that need the torques, e.g. scripts/inference_hypothesis_check.py; the
    torques of ended trials are not defined, `RunningRows`)."""
    check_human_kind(human_kind)
    c = scene.config
    n = trials.states.shape[0]
    human = SimulatedHuman(scene, human_kind, trials.human_goals, torch.Generator().manual_seed(trials.seed + 1))
    if hasattr(controller, "reset"):
        controller.reset(n)
    counts = {"interventions": torch.zeros(n, dtype=torch.long), "fallbacks": torch.zeros(n, dtype=torch.long)}
    traj: dict[str, list] = {"state": [], "human_goal": [], "human_belief": []}
    running = RunningRows(scene)

    def step(k: int, x: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        running.start(active)
        u_r, report = running.control(controller, x)
        if report is not None:
            counts["interventions"] += torch.as_tensor(report.intervened).long() & active.long()
            counts["fallbacks"] += torch.as_tensor(report.fallback_used).long() & active.long()
        u_h = human.act(x)
        if on_step is not None:
            on_step(k, x, u_r, u_h, active)
        x_next = running.step(x, u_r, u_h)
        human.observe(x, u_r, active, x_next=x_next)
        return x_next

    def keep(k: int, x: torch.Tensor) -> None:
        traj["state"].append(x.numpy().copy())
        traj["human_goal"].append(human.goal.numpy().copy())
        traj["human_belief"].append(human.belief.numpy().copy())  # (B, G): its belief over the robot's goal

    x0 = trials.states.clone()
    if record:
        keep(0, x0)
    ticks = progress_steps(c.steps, desc or "closed loop", progress)  # a bar, or lines where not a terminal
    ep, _ = rollout(x0, c.steps, step, running.margins, keep if record else None, ticks=ticks)
    return Outcomes(
        ep.collision.numpy(),
        ep.completion.numpy(),
        ep.end_step.numpy(),
        human.switches.numpy(),
        counts["interventions"].numpy(),
        {k: np.stack(v, 1) for k, v in traj.items()} if record else {},
        counts["fallbacks"].numpy(),
    )


def summarise_outcomes(out: Outcomes, dt: float) -> dict:
    """A results row: the rates and times, the human's switch rate, a filter's intervention share."""
    row = out.summary(dt) | {"human_switch_rate": float((out.human_switches > 0).mean())}
    if out.interventions is not None and out.interventions.any():
        row["intervention_share"] = float(out.interventions.sum() / out.end_step.sum())
    return row
