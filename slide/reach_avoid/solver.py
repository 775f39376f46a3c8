"""ISAACS-style reach-avoid soft actor-critic for two-player games (robot minimises, adversary maximises).

One file, read top to bottom: config, the backup, replay buffer, the solver (collection, updates,
leaderboard, evaluation), checkpoints, and a micro-benchmark.  Conventions (paper Sec. III-IV,
DESIGN.md Sec. 6):

* margins ``l`` (target: l <= 0) and ``g`` (failure: g > 0) are taken at the state where a
  transition *starts*; a transition is *terminal* when that state is in the target or failure set,
  and its critic target is ``max(l, g)``, moved ``terminal_margin`` further from zero (up in the
  failure set, down in the target; 0 by default, 0.05 on the arm games).  An episode ends after
  its terminal transition or at the time limit; the time limit is a truncation, so that
  transition still bootstraps.
* non-terminal target: ``y = (1-γ) max(l, g) + γ max(g, min(l, Q'))`` (``propagate_failure``:
  ``Q'`` in place of ``min(l, Q')``) with ``Q'`` the larger of the two target critics at the next
  state (default ``target_twin_weight=1``), next actions drawn from the current actors.  The
  robot minimises, so the larger twin is the pessimistic (conservative) estimate: it biases
  critic error toward "less safe" rather than letting the robot exploit optimistic errors (the
  twin-min of maximising SAC, mirrored).  The price is a positive bias that accumulates along
  long reach horizons; ``target_twin_weight`` < 1 trades it.
* ``mean_rows_n_step`` > 1: a transition from an environment where the robot played its actor's
  mean composes that backup along its own next stored steps before bootstrapping (see SolverConfig).
* ``margin_shaping`` > 0: the backup sees both margins through an odd increasing φ (same sets, same
  optimal moves; see SolverConfig). Both options act in ``_backup``, the one place targets are formed.
* ``greedy_actor_weight`` > 0: the robot actor's loss also pulls its mean toward the critic's own
  lowest-Q torque on a grid, where that beats the mean (``_greedy_targets``; see SolverConfig).
* both actors observe the state only (simultaneous moves, as the paper's π_H(x_e)).
* actor losses: robot ``max(Q1, Q2) + α_R log π_R`` (it minimises the pessimistic Q); adversary
  ``-min(Q1, Q2) + α_A log π_A``; each uses the *other* player's action stored in the buffer (as
  ISAACS does), so the robot trains against the mix of adversaries that generated the data.
* schedule: (1) robot vs a uniformly random adversary, (2) adversary vs the frozen robot,
  (3) alternating blocks; after each adversary block the current adversary joins a leaderboard of
  the strongest past adversaries (lowest robot success in paired deterministic rollouts), and the
  robot's environments play the current adversary or a leaderboard member.
* ``select_robot`` / ``average_robot``: the robot is also kept at the end of each robot block, and
  the export deploys the snapshot the game scores best (``select_robot_snapshot``) or the weight
  average of the last K (``average_robot_snapshots``).
* ``ema_robot`` > 0: an exponential moving average of the robot's weights is kept through the
  alternating phase (``robot_ema``); ``deploy_ema`` exports it. Neither changes training;
  ``ema_robot_acts`` does: the EMA then plays the mean-acting environments and the critic target.
"""
from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import torch
from torch import Tensor
from torch.nn import functional as F
from tqdm import tqdm

from ..io import atomic_torch_save
from .game import ReachAvoidGame
from .networks import SquashedGaussianActor, TwinCritic, average_weights, from_box, to_box

__all__ = [
    "SolverConfig",
    "ReachAvoidSolver",
    "ReplayBuffer",
    "CheckpointError",
    "reach_avoid_target",
    "shape_margin",
    "gamma_at",
    "append_jsonl",
    "benchmark_update_speed",
]

CHECKPOINT_FORMAT = "slide.reach_avoid/1"


@dataclass
class SolverConfig:
    """Every hyper-parameter of a run; saved with each checkpoint.  Step counts are gradient steps.
    The measurements quoted below are in paper_results/diagnostics/headline_investigation.md."""

    seed: int = 0
    device: str = "cpu"
    # networks (the paper's arm game: 4 hidden layers of 256 for actors and critics)
    hidden: int = 256
    depth: int = 4
    activation: str = "relu"
    # data collection
    n_envs: int = 256  # environments stepped together as one batch
    # fresh states for finished environments come from a pool that one batched game.reset (and one
    # batched observation) refills this many at a time, not from a small call every env step (a
    # reset's rejection sampling is op-overhead-bound: 16 ms for 1 state, about as long as for 1024
    # on the arm game). 0 = a reset call per env step, the stream of runs from before the pool.
    reset_pool: int = 0
    buffer_size: int = 1_000_000  # transitions kept (ring buffer)
    learning_starts: int = 10_000  # transitions with uniform-random actions before the first update
    updates_per_iter: int = 1  # gradient steps per batched environment step (n_envs transitions)
    batch_size: int = 256
    # optimisation
    lr_critic: float = 3e-4
    lr_actor: float = 3e-4
    lr_alpha: float = 3e-4
    tau: float = 0.005  # Polyak rate of the target critic, every gradient step
    # twin reduction in the critic target: mean + w |Q1 - Q2| / 2, i.e. w = 1 the max (conservative
    # for the minimising robot, ISAACS), w = 0 the mean, w = -1 the min
    target_twin_weight: float = 1.0
    actor_every: int = 2  # actor and temperature updates every this many gradient steps
    grad_clip: float = 0.0  # max gradient norm per network; 0 = no clipping
    # entropy (measured in the normalised action space [-1, 1]^d)
    alpha_robot: float = 0.05  # initial temperature
    alpha_adversary: float = 0.05
    learn_alpha: bool = True
    target_entropy_per_dim: float = -1.0  # SAC default: -1 nat per action dimension
    # discount: 1 - γ shrinks geometrically from 1 - gamma_start to 1 - gamma_end
    gamma_start: float = 0.9
    gamma_end: float = 0.999
    gamma_anneal_steps: int = 200_000
    # Terminal values are pushed this far from zero (failure up, target down; sign unchanged).
    # Episodes end at the first crossing, where |l| and |g| are only as large as one step's travel
    # (millimetres on the arm), while the (1-γ) max(l, g) term adds up along the way to a reach:
    # at γ = 0.99 a 12-step reach from 0.3 m gathers about +0.02, more than a collision's penetration,
    # so the learned sign said "unsafe" for 96% of start states and avoidance barely paid. 0 = off.
    terminal_margin: float = 0.0
    # Added on top of terminal_margin to a collision's terminal value (sign unchanged, so {V <= 0}
    # is too). Alone it barely reaches the policy: the continuation max(g, min(l, Q')) caps it at
    # l one step before the collision, so a lost state's value stays the closest approach to an
    # object before the failure (paper Eq. 6), and a shallow collision near an object remains a
    # cheaper loss than keeping clear far from one. See propagate_failure. 0 = off (the shipped
    # policies): at 0.3 on the viscous scene Robust-RA collided more, not less.
    failure_penalty: float = 0.0
    # Drop the min with l from the continuation: y = (1-γ) max(l, g) + γ max(g, Q'). This differs
    # from Eq. 6 only where Q' > l (the future is worse than the current distance to an object):
    # there a collision's value, with failure_penalty, propagates back instead of being capped, so
    # waiting clear (value -> l) becomes a cheaper loss than a race the worst case can stop.
    # Where Q' <= l (every winning state) the target is unchanged. False = Eq. 6 (the shipped policies).
    propagate_failure: bool = False
    # The robot's next action in the critic target: a sample of its actor (SAC; False) or the actor's
    # mean, the policy that is deployed (True). A sampled target values what the noisy behaviour
    # policy would do: next to a target the actor's noise alone walks the arm in, so every torque,
    # zero included, looks like a reach, and the deployed mean may hover 1-2 cm outside the target
    # circle for the whole episode (SLIDE on capable-human-14: 6.7% timeouts deterministic, 0.0%
    # sampled, same checkpoint). The mean makes the critic value the deployed policy instead.
    deterministic_robot_target: bool = False
    # Share of the training environments (the last rows) in which the robot acts with its actor's
    # mean instead of a sample, so the buffer holds the states the deployed policy visits, such as
    # hovering next to a target, and the critic and actor learn there. 0 = all sampled (SAC). With
    # deterministic_robot_target and 0.25, SLIDE on capable-human-14 stopped hovering at training seed 0
    # (0.00% timeouts) but not at seed 1 (25.9%): it narrows the gap, it does not close it.
    mean_action_share: float = 0.0
    # Targets of the mean-acting environments' transitions (see mean_action_share) compose the
    # reach-avoid backup along their own next n - 1 stored steps (stopping at the episode's end or
    # the newest data) before bootstrapping; 1 = one-step (the shipped policies). Where the mean
    # hovers, the next state is the same hover and a one-step target only moves an optimistic value
    # toward l by (1 - γ) of the gap per target-network generation (1% at γ = 0.99: SLIDE's hover
    # values stayed at -0.024 where hovering for ever is worth +0.036); an n-step target moves it by
    # 1 - γ^n (10% at n = 10), and its n stored steps show that the hover does not reach. Measured
    # (capable-human-14, n = 10, two training seeds): the bias went (Q ~ l at the stalls), the hovering
    # did not; the critic's own lowest-Q torque finishes there, the actor does not find it.
    mean_rows_n_step: int = 1
    # Margin shaping scale c (m): the backup sees φ(l), φ(g) with φ(m) = sign(m) c log(1 + |m|/c),
    # odd and strictly increasing, the identity near zero. The undiscounted reach-avoid value of
    # shaped margins is φ of the unshaped value, so its sets {V <= 0} and its optimal policies are the
    # same (a brute-force test checks this); what changes is the learning signal: φ compresses the
    # large margins of far states and keeps the centimetres next to a target, where a hover and a
    # reach differ by 0.02-0.04 in a value that spans 0.8. Measured (capable-human-14 with the n-step
    # flags, two training seeds): SLIDE the fastest at both, but it collided in 1.85% of the trials at
    # seed 0 and hovered in 13.65% at seed 1. 0 = off (the shipped policies).
    margin_shaping: float = 0.0
    # Critic-guided robot actor step (as QT-Opt acts by search over its critic): at each robot actor
    # update, Q (the larger twin, against the stored adversary action) is evaluated on a
    # greedy_actor_grid ** 2 grid of robot torques (unit box, ends at ±0.95) for the first
    # greedy_actor_rows states of the batch. Where the grid's lowest Q beats the actor's mean by more
    # than greedy_actor_gap, the loss adds greedy_actor_weight × |mean − best|² (unit box, averaged
    # over those rows). Why: with n-step targets and shaping the critic values a hover as what it is,
    # and its own lowest-Q torque finishes (98% completions as a diagnostic), but the actor's local
    # gradient does not leave the hover (13.65% timeouts at one training seed). Measured there with
    # weight 0.1: the actor then followed the critic (0.005 above the grid's best at its stalls), but
    # the critic was optimistic at those stalls and SLIDE's timeouts rose to 21.10%. 0 = off.
    greedy_actor_weight: float = 0.0
    greedy_actor_rows: int = 32
    greedy_actor_grid: int = 9
    greedy_actor_gap: float = 0.002
    # Robot snapshot selection (ISAACS keeps a leaderboard of controllers as well as of disturbances):
    # keep the robot actor as it stands at the end of each robot block of the alternating phase (the
    # pretrained one included) and, at export, deploy the candidate (those and the final robot) with the
    # best mean of success - failure in paired deterministic game rollouts against a uniform-random
    # adversary, every final leaderboard member and the final adversary (`select_robot`). Why: the
    # deployed mean's in-game outcome swings between consecutive robot blocks (the current adversary's
    # success 0.29-0.66 over SLIDE's last six at one seed), and which block the schedule happens to end
    # on has decided collisions (seed 0) or hovering (seed 1). The run's checkpoint keeps the final
    # robot (resume and extend are unchanged); only the export differs. False = the final robot.
    select_robot: bool = False
    select_envs: int = 0  # rollouts per (candidate, adversary) pair; 0 = eval_envs
    # Robot weight averaging (export only; keeps the same snapshots): deploy the parameter-wise mean of
    # the last K robot candidates (the final robot and the K - 1 latest snapshots), as stochastic
    # weight averaging does (`average_robot_snapshots`). Why: the deployed outcome against the
    # simulated human moves widely between consecutive robot blocks (Robust-RA, capable-human-14:
    # completions 14.5-91.3% over one run's seven candidates), and the game's score did not rank them
    # (its pick collided in 11% of the trials; scripts/robot_snapshots_check.py). 0 = off. Exclusive
    # with select_robot and deploy_ema.
    average_robot: int = 0
    # Robot weight EMA (Polyak averaging of the actor, the training-time form of the average above):
    # keep robot_ema, set to the pretrained robot at the first robot step of the alternating phase and
    # moved ema_robot of the way toward the robot after each of its actor steps there; the snapshots are
    # kept too. Alone (without ema_robot_acts) it never acts in training, so the run is bitwise the one
    # without it. 0.001 gives a mean age of one robot block's actor steps on the arm schedule, as the
    # last-3 average has. 0 = off.
    ema_robot: float = 0.0
    deploy_ema: bool = False  # the export deploys robot_ema (needs ema_robot > 0)
    # The EMA also plays where the deployed policy is meant (needs ema_robot > 0): the mean-acting
    # environments (mean_action_share) and, with deterministic_robot_target, the robot's next action in
    # the critic target; until the EMA exists, the robot itself. Why: the critic then values, and the
    # buffer holds the states of, the network the export deploys, which the averages above never run in
    # training (as TD3 bootstraps on a slowly moving target actor). Unlike ema_robot alone it changes
    # training. Not yet measured at scale. False = off.
    ema_robot_acts: bool = False
    # schedule
    pretrain_robot_steps: int = 100_000  # phase 1: robot vs uniform-random adversary
    pretrain_adversary_steps: int = 50_000  # phase 2: adversary vs frozen robot
    alternate_steps: int = 200_000  # phase 3: alternating blocks
    adversary_block: int = 5_000
    robot_block: int = 5_000
    # leaderboard of past adversaries (phase 3)
    leaderboard_size: int = 5
    p_current_adversary: float = 0.5  # else a leaderboard member, softmax on its strength
    leaderboard_temperature: float = 5.0  # softmax weight on (1 - robot success rate)
    eval_envs: int = 256  # rollouts per adversary in each leaderboard evaluation
    eval_steps: int = 0  # rollout length; 0 = the game's max_steps
    # logging and checkpoints (at the first batched env step at or after each multiple)
    log_every: int = 5_000
    checkpoint_every: int = 0  # 0 = only at the end of train() (when a path is given)
    checkpoint_buffer: bool = True  # include the replay buffer (needed for an exact resume)

    @property
    def total_steps(self) -> int:
        return self.pretrain_robot_steps + self.pretrain_adversary_steps + self.alternate_steps

    def validate(self) -> None:
        """Raise ValueError on an inconsistent configuration."""
        pos = ["hidden", "depth", "n_envs", "buffer_size", "updates_per_iter", "batch_size",
               "actor_every", "adversary_block", "robot_block", "leaderboard_size", "eval_envs",
               "log_every", "gamma_anneal_steps", "mean_rows_n_step", "greedy_actor_rows"]
        for name in pos:
            if int(getattr(self, name)) < 1:
                raise ValueError(f"SolverConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ["learning_starts", "pretrain_robot_steps", "pretrain_adversary_steps",
                     "alternate_steps", "eval_steps", "checkpoint_every", "select_envs", "reset_pool"]:
            if int(getattr(self, name)) < 0:
                raise ValueError(f"SolverConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 < self.gamma_start <= self.gamma_end < 1.0:
            raise ValueError("need 0 < gamma_start <= gamma_end < 1, "
                             f"got {self.gamma_start}, {self.gamma_end}")
        if not (self.terminal_margin >= 0.0 and math.isfinite(self.terminal_margin)):
            raise ValueError(f"terminal_margin must be a finite number >= 0, got {self.terminal_margin}")
        for name in ("greedy_actor_weight", "greedy_actor_gap"):
            if not (getattr(self, name) >= 0.0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"SolverConfig.{name} must be a finite number >= 0, got {getattr(self, name)}")
        if self.greedy_actor_grid < 2:
            raise ValueError(f"SolverConfig.greedy_actor_grid needs at least 2 torques per joint, got {self.greedy_actor_grid}")
        if not (self.margin_shaping >= 0.0 and math.isfinite(self.margin_shaping)):
            raise ValueError(f"margin_shaping must be a finite length >= 0 (m), got {self.margin_shaping}")
        if not 0.0 <= self.mean_action_share <= 1.0:
            raise ValueError(f"mean_action_share must lie in [0, 1], got {self.mean_action_share}")
        if not (self.failure_penalty >= 0.0 and math.isfinite(self.failure_penalty)):
            raise ValueError(f"failure_penalty must be a finite number >= 0, got {self.failure_penalty}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        if not 0.0 <= self.p_current_adversary <= 1.0:
            raise ValueError(f"p_current_adversary must be in [0, 1], got {self.p_current_adversary}")
        if self.alpha_robot <= 0 or self.alpha_adversary <= 0:
            raise ValueError("initial temperatures must be > 0")
        if not -1.0 <= self.target_twin_weight <= 1.0:
            raise ValueError(f"target_twin_weight must be in [-1, 1], got {self.target_twin_weight}")
        if self.average_robot < 0 or self.average_robot == 1:
            raise ValueError(f"SolverConfig.average_robot averages K >= 2 robots (0 = off), got {self.average_robot}")
        if not 0.0 <= self.ema_robot <= 1.0:
            raise ValueError(f"SolverConfig.ema_robot is a rate in [0, 1] (0 = off), got {self.ema_robot}")
        if self.ema_robot_acts and not self.ema_robot > 0:
            raise ValueError("SolverConfig.ema_robot_acts lets the robot's weight EMA act: set ema_robot > 0")
        if self.deploy_ema and not self.ema_robot > 0:
            raise ValueError("SolverConfig.deploy_ema exports the robot's weight EMA: train with ema_robot > 0")
        if sum((bool(self.select_robot), self.average_robot > 0, bool(self.deploy_ema))) > 1:
            raise ValueError("SolverConfig.select_robot, average_robot and deploy_ema each choose the "
                             "exported robot: set one")
        if self.batch_size > self.buffer_size or self.learning_starts > self.buffer_size:
            raise ValueError("batch_size and learning_starts must not exceed buffer_size")


def gamma_at(cfg: SolverConfig, step: int) -> float:
    """Discount at a gradient step: log-linear in 1 - γ, from gamma_start to gamma_end."""
    frac = min(max(step, 0) / cfg.gamma_anneal_steps, 1.0)
    return 1.0 - (1.0 - cfg.gamma_start) * ((1.0 - cfg.gamma_end) / (1.0 - cfg.gamma_start)) ** frac


def shape_margin(m: Tensor, scale: float) -> Tensor:
    """φ(m) = sign(m) c log(1 + |m|/c): odd, strictly increasing, slope 1 at zero; c = 0 is the identity."""
    if not scale:
        return m
    return torch.sign(m) * scale * torch.log1p(m.abs() / scale)


def reach_avoid_target(l: Tensor, g: Tensor, q_next: Tensor, terminal: Tensor, gamma: float,
                       terminal_margin: float = 0.0, failure_penalty: float = 0.0,
                       propagate_failure: bool = False) -> Tensor:
    """Discounted reach-avoid critic target (ISAACS "reach-avoid" mode), elementwise.

    ``y = (1-γ) max(l, g) + γ max(g, min(l, q_next))``, and ``y = max(l, g) ± terminal_margin``
    where ``terminal`` (+ in the failure set, g > 0, which wins over a same-step reach; − in the
    target), and a failure's raised by ``failure_penalty`` more. Both move terminal values away
    from zero without changing their sign, so the reach-avoid set {V <= 0} of the undiscounted game
    is unchanged. ``propagate_failure`` drops the min with ``l`` from the continuation; see
    ``SolverConfig``.
    """
    stop = torch.maximum(l, g)
    reach_or_go_on = q_next if propagate_failure else torch.minimum(l, q_next)
    cont = (1.0 - gamma) * stop + gamma * torch.maximum(g, reach_or_go_on)
    if terminal_margin or failure_penalty:
        stop = stop + torch.where(g > 0, terminal_margin + failure_penalty, -terminal_margin)
    return torch.where(terminal, stop, cont)


def append_jsonl(path: str | os.PathLike, record: dict) -> None:
    """Append one JSON record as a line (creating parent folders)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with p.open("a") as f:
        f.write(json.dumps(record, sort_keys=True) + "\n")


class CheckpointError(ValueError):
    """A checkpoint file is missing, truncated or not a solver checkpoint."""


class ReplayBuffer:
    """Preallocated ring buffer of transitions, all fields as tensors with a leading index."""

    def __init__(self, capacity: int, spec: dict[str, tuple[tuple[int, ...], torch.dtype]],
                 device: str = "cpu") -> None:
        self.capacity = int(capacity)
        self.data = {k: torch.zeros((self.capacity, *shape), dtype=dt, device=device)
                     for k, (shape, dt) in spec.items()}
        self.ptr = 0
        self.size = 0

    def add(self, batch: dict[str, Tensor]) -> None:
        n = next(iter(batch.values())).shape[0]
        if n > self.capacity:
            raise ValueError(f"cannot add {n} transitions to a buffer of {self.capacity}")
        idx = (self.ptr + torch.arange(n, device=self.data[next(iter(self.data))].device)) % self.capacity
        for k, buf in self.data.items():
            buf[idx] = batch[k]
        self.ptr = (self.ptr + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, generator: torch.Generator) -> dict[str, Tensor]:
        return self.take(self.sample_index(batch_size, generator))

    def sample_index(self, batch_size: int, generator: torch.Generator) -> Tensor:
        """Uniform row indices of stored transitions."""
        return torch.randint(self.size, (batch_size,), generator=generator, device=generator.device)

    def take(self, idx: Tensor, keys: tuple[str, ...] | None = None) -> dict[str, Tensor]:
        """The fields (all, or ``keys``) of rows ``idx``."""
        return {k: self.data[k][idx] for k in (keys or self.data)}

    def rows_after(self, idx: Tensor) -> Tensor:
        """How many rows were written after each row ``idx`` (ring order, oldest first)."""
        return (self.ptr - 1 - idx) % self.capacity

    def state_dict(self) -> dict:
        return {"ptr": self.ptr, "size": self.size,
                "data": {k: v[: self.size].clone() for k, v in self.data.items()}}

    def load_state_dict(self, sd: dict) -> None:
        self.ptr, self.size = int(sd["ptr"]), int(sd["size"])
        for k, v in sd["data"].items():
            self.data[k][: self.size] = v


def _check_tensor(name: str, t: Any, shape: tuple[int | None, ...]) -> Tensor:
    """Validate a public input: a finite float tensor of the given shape (None = any)."""
    if not isinstance(t, Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if t.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, t.shape)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {tuple(t.shape)}")
    if not t.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got {t.dtype}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} contains NaN or inf")
    return t


class _Frozen:
    """Context manager: no gradients into these parameters."""

    def __init__(self, params: list[Tensor]) -> None:
        self.params = params

    def __enter__(self) -> None:
        for p in self.params:
            p.requires_grad_(False)

    def __exit__(self, *exc: object) -> None:
        for p in self.params:
            p.requires_grad_(True)


def _same_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    """Whether two networks of one architecture hold equal parameters."""
    return all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters(), strict=True))


class ReachAvoidSolver:
    """Train and query a reach-avoid actor-critic on any ``ReachAvoidGame``."""

    def __init__(self, game: ReachAvoidGame | None, config: SolverConfig | None = None,
                 *, _dims: dict | None = None) -> None:
        cfg = config or SolverConfig()
        cfg.validate()
        self.cfg = cfg
        self.game = game
        self.device = torch.device(cfg.device)
        if game is not None:
            rl, rh = game.robot_box()
            al, ah = game.adversary_full_box()
            dims = {"obs_dim": int(game.obs_dim), "robot_dim": int(game.robot_action_dim),
                    "adv_dim": int(game.adversary_action_dim), "max_steps": int(game.max_steps),
                    "robot_low": rl.float(), "robot_high": rh.float(),
                    "adv_low": al.float(), "adv_high": ah.float()}
        elif _dims is not None:
            dims = _dims
        else:
            raise ValueError("ReachAvoidSolver needs a game (or a checkpoint via load())")
        self.dims = dims
        self.obs_dim, self.robot_dim, self.adv_dim = dims["obs_dim"], dims["robot_dim"], dims["adv_dim"]
        dev = self.device
        self.robot_low, self.robot_high = dims["robot_low"].to(dev), dims["robot_high"].to(dev)
        self.adv_low, self.adv_high = dims["adv_low"].to(dev), dims["adv_high"].to(dev)

        # Networks: initialised from the seed without touching the global RNG stream.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            net = dict(hidden=cfg.hidden, depth=cfg.depth, activation=cfg.activation)
            self.critic = TwinCritic(self.obs_dim, self.robot_dim, self.adv_dim, **net).to(dev)
            self.robot = SquashedGaussianActor(self.obs_dim, self.robot_dim, **net).to(dev)
            self.adversary = SquashedGaussianActor(self.obs_dim, self.adv_dim, **net).to(dev)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self._params = {"critic": list(self.critic.parameters()), "robot": list(self.robot.parameters()),
                        "adversary": list(self.adversary.parameters()),
                        "critic_target": list(self.critic_target.parameters())}
        self.log_alpha = {
            "robot": torch.tensor(math.log(cfg.alpha_robot), device=dev, requires_grad=True),
            "adversary": torch.tensor(math.log(cfg.alpha_adversary), device=dev, requires_grad=True),
        }
        self.opt = {
            "critic": torch.optim.Adam(self.critic.parameters(), lr=cfg.lr_critic),
            "robot": torch.optim.Adam(self.robot.parameters(), lr=cfg.lr_actor),
            "adversary": torch.optim.Adam(self.adversary.parameters(), lr=cfg.lr_actor),
            "alpha_robot": torch.optim.Adam([self.log_alpha["robot"]], lr=cfg.lr_alpha),
            "alpha_adversary": torch.optim.Adam([self.log_alpha["adversary"]], lr=cfg.lr_alpha),
        }
        self.leaderboard: list[dict] = []  # {"score": robot success rate vs it, "born": grad step}
        self._lb_modules: list[SquashedGaussianActor] = []  # the members' frozen networks
        # robot actors at the ends of the alternating phase's robot blocks (select_robot): {"born", "actor"}
        self.robot_snapshots: list[dict] = []
        # the exponential moving average of the robot's weights (ema_robot); None until its first step
        self.robot_ema: SquashedGaussianActor | None = None
        self.grad_steps = 0
        self.env_steps = 0
        self.wall_time = 0.0
        self.eval_count = 0
        # seconds spent acting (actor sampling), in the game (step, observe, box, resets), in
        # gradient steps and in leaderboard evaluations; the game may split its share (`timers`)
        self.time_split = {"act": 0.0, "env": 0.0, "update": 0.0, "evaluate": 0.0}
        self._train_ready = False

    # ------------------------------------------------------------------ schedule
    def phase_at(self, step: int) -> str:
        """'robot' (pretrain), 'adversary' (pretrain), 'alt_adversary' or 'alt_robot' at a step."""
        c = self.cfg
        if step < c.pretrain_robot_steps:
            return "robot"
        if step < c.pretrain_robot_steps + c.pretrain_adversary_steps:
            return "adversary"
        j = (step - c.pretrain_robot_steps - c.pretrain_adversary_steps) % (c.adversary_block + c.robot_block)
        return "alt_adversary" if j < c.adversary_block else "alt_robot"

    def _leaderboard_due(self, step: int) -> bool:
        c = self.cfg
        j = step - c.pretrain_robot_steps - c.pretrain_adversary_steps
        return j >= 0 and j % (c.adversary_block + c.robot_block) == c.adversary_block

    def _robot_snapshot_due(self, step: int) -> bool:
        """An adversary block of the alternating phase starts here: the robot is frozen as it stands."""
        c = self.cfg
        j = step - c.pretrain_robot_steps - c.pretrain_adversary_steps
        keep = c.select_robot or c.average_robot > 0 or c.ema_robot > 0
        return keep and j >= 0 and j % (c.adversary_block + c.robot_block) == 0

    # ------------------------------------------------------------------ training state
    def _init_training(self) -> None:
        if self.game is None:
            raise ValueError("this solver was loaded without a game; pass game= to load() to train")
        c, dev = self.cfg, self.device
        # actions, batches and leaderboard draws (on the solver's device); env resets (CPU, the game's)
        self.rng = torch.Generator(device=dev).manual_seed(c.seed + 1)
        self.env_rng = torch.Generator().manual_seed(c.seed + 2)
        o, r, a = self.obs_dim, self.robot_dim, self.adv_dim
        f32 = torch.float32
        spec = {"obs": ((o,), f32), "a_r": ((r,), f32), "a_a": ((a,), f32), "l": ((), f32),
                "g": ((), f32), "terminal": ((), torch.bool), "next_obs": ((o,), f32),
                "low": ((a,), f32), "high": ((a,), f32), "next_low": ((a,), f32), "next_high": ((a,), f32),
                # the episode ended here (terminal or time limit); the robot played its actor's mean
                "done": ((), torch.bool), "mean_row": ((), torch.bool)}
        self.buffer = ReplayBuffer(c.buffer_size, spec, device=c.device)
        self.env_state = self.game.reset(c.n_envs, self.env_rng).to(dev)
        self._pool: list[Tensor] | None = None  # game states, then their observation, margins and box
        self.env_t = torch.zeros(c.n_envs, dtype=torch.long, device=dev)
        self.env_adv = torch.full((c.n_envs,), -1, dtype=torch.long, device=dev)
        self._chunk = self._new_chunk()
        self._last_eval: dict = {}
        self._refresh_cache()
        self._train_ready = True

    def _new_chunk(self) -> dict:
        return {"critic_loss": 0.0, "n_critic": 0, "robot_loss": 0.0, "n_robot": 0,
                "adversary_loss": 0.0, "n_adversary": 0, "episodes": 0, "successes": 0,
                "failures": 0, "timeouts": 0, "q_mean": 0.0, "greedy_share": 0.0}

    def _cache_rows(self, s: Tensor) -> list[Tensor]:
        """Observation, margins and adversary box of game states s, as the solver caches them."""
        new = [self.game.observe(s), self.game.target_margin(s), self.game.failure_margin(s),
               *self.game.adversary_box(s)]
        return [t.to(self.device, torch.float32).clone() for t in new]

    def _refresh_cache(self, rows: Tensor | None = None, new: list[Tensor] | None = None) -> None:
        """Cache the observation, margins and adversary box of the current env states (all rows or
        some; `new`: those rows' values, already computed)."""
        if new is None:
            new = self._cache_rows(self.env_state if rows is None else self.env_state[rows])
        if rows is None:
            self._obs, self._l, self._g, self._low, self._high = new
        else:
            for buf, t in zip((self._obs, self._l, self._g, self._low, self._high), new):
                buf[rows] = t

    def _fresh_states(self, k: int) -> tuple[Tensor, list[Tensor] | None]:
        """k fresh game states for finished environments, with their cache rows when they come from
        the pool (SolverConfig.reset_pool: game.reset's rows in order, refilled a pool at a time)."""
        c = self.cfg
        if c.reset_pool == 0:
            return self.game.reset(k, self.env_rng).to(self.device), None
        while self._pool is None or self._pool[0].shape[0] < k:
            s = self.game.reset(c.reset_pool, self.env_rng).to(self.device)
            new = [s, *self._cache_rows(s)]
            self._pool = new if self._pool is None else [torch.cat(pair) for pair in zip(self._pool, new)]
        taken = [t[:k] for t in self._pool]
        self._pool = [t[k:] for t in self._pool]
        return taken[0], taken[1:]

    def _adv_to_full(self, a_unit: Tensor, low: Tensor, high: Tensor) -> tuple[Tensor, Tensor]:
        """Squashed adversary output -> (physical action in its per-state box, critic-normalised)."""
        u = to_box(a_unit, low, high)
        return u, from_box(u, self.adv_low, self.adv_high)

    def _uniform(self, n: int, d: int) -> Tensor:
        return 2.0 * torch.rand(n, d, generator=self.rng, device=self.device) - 1.0

    def _draw_adversaries(self, rows: Tensor) -> None:
        """Assign each env in ``rows`` the current adversary (-1) or a leaderboard member."""
        n = int(rows.numel())
        if n == 0:
            return
        if not self.leaderboard:
            self.env_adv[rows] = -1
            return
        strength = torch.tensor([1.0 - m["score"] for m in self.leaderboard], device=self.device)
        probs = torch.softmax(self.cfg.leaderboard_temperature * strength, 0)
        member = torch.multinomial(probs, n, replacement=True, generator=self.rng)
        use_cur = torch.rand(n, generator=self.rng, device=self.device) < self.cfg.p_current_adversary
        self.env_adv[rows] = torch.where(use_cur, torch.full_like(member, -1), member)

    # ------------------------------------------------------------------ collection
    @torch.no_grad()
    def _collect(self, phase: str | None) -> None:
        """One batched env step: act, store n_envs transitions, reset finished envs in place."""
        c, game = self.cfg, self.game
        n = c.n_envs
        t_act = time.perf_counter()
        obs, low, high = self._obs, self._low, self._high
        mean_row = torch.zeros(n, dtype=torch.bool, device=self.device)
        if phase is None:  # warm-up: both players uniform
            a_r = self._uniform(n, self.robot_dim)
        else:
            a_r, _ = self.robot.sample(obs, self.rng)
            k = round(c.mean_action_share * n)
            if k:  # these environments play the deployed policy
                a_r[n - k:] = self._mean_robot().deterministic(obs[n - k:])
                mean_row[n - k:] = True
        if phase is None or phase == "robot":
            a_a_unit = self._uniform(n, self.adv_dim)
        elif phase == "alt_robot":
            a_a_unit = torch.empty(n, self.adv_dim, device=self.device)
            for k in torch.unique(self.env_adv).tolist():  # sorted: deterministic RNG order
                m = self.env_adv == k
                actor = self.adversary if k < 0 else self._lb_modules[k]
                a_a_unit[m] = actor.sample(obs[m], self.rng)[0]
        else:
            a_a_unit, _ = self.adversary.sample(obs, self.rng)
        u_r = to_box(a_r, self.robot_low, self.robot_high)
        u_a, a_a = self._adv_to_full(a_a_unit, low, high)
        t_env = time.perf_counter()
        self.time_split["act"] += t_env - t_act
        game_t0 = dict(getattr(game, "timers", None) or {})

        next_state = game.step(self.env_state, u_r, u_a)
        next_obs = game.observe(next_state).to(self.device, torch.float32).clone()
        next_low, next_high = [t.to(self.device, torch.float32).clone() for t in game.adversary_box(next_state)]
        terminal = (self._l <= 0) | (self._g > 0)
        self.env_t += 1
        done = terminal | (self.env_t >= game.max_steps)
        self.buffer.add({"obs": obs, "a_r": from_box(u_r, self.robot_low, self.robot_high),
                         "a_a": a_a, "l": self._l, "g": self._g, "terminal": terminal,
                         "next_obs": next_obs, "low": low, "high": high,
                         "next_low": next_low, "next_high": next_high, "done": done, "mean_row": mean_row})
        ch = self._chunk
        ch["episodes"] += int(done.sum())
        ch["failures"] += int((self._g > 0).sum())
        ch["successes"] += int(((self._l <= 0) & (self._g <= 0)).sum())
        ch["timeouts"] += int((done & ~terminal).sum())

        self.env_state = next_state
        self._obs, self._low, self._high = next_obs, next_low, next_high
        self._l = game.target_margin(next_state).to(self.device, torch.float32).clone()
        self._g = game.failure_margin(next_state).to(self.device, torch.float32).clone()
        rows = done.nonzero().squeeze(-1)
        if rows.numel():
            self.env_state = self.env_state.clone()
            fresh, cache_rows = self._fresh_states(int(rows.numel()))
            self.env_state[rows] = fresh
            self.env_t[rows] = 0
            self._refresh_cache(rows, cache_rows)
            if phase == "alt_robot":
                self._draw_adversaries(rows)
        self.env_steps += n
        self.time_split["env"] += time.perf_counter() - t_env
        for k, v in (getattr(game, "timers", None) or {}).items():  # the game's parts of this env step
            self.time_split[f"env.{k}"] = self.time_split.get(f"env.{k}", 0.0) + v - game_t0.get(k, 0.0)

    # ------------------------------------------------------------------ updates
    def _mean_robot(self) -> SquashedGaussianActor:
        """The network whose mean stands for the deployed policy in training: the robot's weight EMA
        once it exists if ema_robot_acts, else the robot."""
        return self.robot_ema if self.cfg.ema_robot_acts and self.robot_ema is not None else self.robot

    def _alpha(self, who: str) -> Tensor:
        return self.log_alpha[who].detach().exp()

    def _step_opt(self, name: str, loss: Tensor, params: list) -> None:
        opt = self.opt[name]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(params, self.cfg.grad_clip)
        opt.step()

    def _update(self, phase: str) -> None:
        """One gradient step: critic always; the phase's actor (and temperature) every actor_every."""
        c = self.cfg
        idx = self.buffer.sample_index(c.batch_size, self.rng)
        b = self.buffer.take(idx)
        gamma = gamma_at(c, self.grad_steps)
        with torch.no_grad():
            chains = self._chains(idx, b["mean_row"]) if c.mean_rows_n_step > 1 else None
            nxt = b  # where the target bootstraps: the next state, or the end of each row's chain
            if chains is not None:
                rows, length = chains
                last = rows.gather(1, (length - 1)[:, None]).squeeze(1)
                nxt = self.buffer.take(last, ("next_obs", "next_low", "next_high"))
            if c.deterministic_robot_target:
                a_r2 = self._mean_robot().deterministic(nxt["next_obs"])
            else:
                a_r2, _ = self.robot.sample(nxt["next_obs"], self.rng)
            if phase == "robot":  # the behaviour adversary of phase 1 is uniform in its box
                a_a2_unit = self._uniform(c.batch_size, self.adv_dim)
            else:
                a_a2_unit, _ = self.adversary.sample(nxt["next_obs"], self.rng)
            _, a_a2 = self._adv_to_full(a_a2_unit, nxt["next_low"], nxt["next_high"])
            q1t, q2t = self.critic_target(nxt["next_obs"], a_r2, a_a2)
            q_next = 0.5 * (q1t + q2t) + 0.5 * c.target_twin_weight * (q1t - q2t).abs()
            if chains is None:
                y = self._backup(b["l"], b["g"], q_next, b["terminal"], gamma)
            else:
                y = self._chain_backup(*chains, q_next, gamma)
        q1, q2 = self.critic(b["obs"], b["a_r"], b["a_a"])
        critic_loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        self._step_opt("critic", critic_loss, self._params["critic"])
        ch = self._chunk
        ch["critic_loss"] += float(critic_loss.detach())
        ch["q_mean"] += float(q1.detach().mean())
        ch["n_critic"] += 1

        if self.grad_steps % c.actor_every == 0:
            target_h = c.target_entropy_per_dim
            if phase in ("robot", "alt_robot"):
                a_r, logp = self.robot.sample(b["obs"], self.rng)
                with _Frozen(self._params["critic"]):
                    q1, q2 = self.critic(b["obs"], a_r, b["a_a"])
                    loss = (torch.maximum(q1, q2) + self._alpha("robot") * logp).mean()
                    if c.greedy_actor_weight > 0:
                        rows = slice(0, c.greedy_actor_rows)
                        best, improves = self._greedy_targets(b["obs"][rows], b["a_a"][rows])
                        pull = ((self.robot.deterministic(b["obs"][rows]) - best) ** 2).sum(1)
                        loss = loss + c.greedy_actor_weight * (pull * improves).mean()
                        ch["greedy_share"] += float(improves.float().mean())
                    if phase == "alt_robot" and c.ema_robot > 0 and self.robot_ema is None:
                        self.robot_ema = copy.deepcopy(self.robot).requires_grad_(False)
                    self._step_opt("robot", loss, self._params["robot"])
                    if phase == "alt_robot" and c.ema_robot > 0:
                        with torch.no_grad():
                            torch._foreach_lerp_(list(self.robot_ema.parameters()), self._params["robot"], c.ema_robot)
                self._update_alpha("robot", logp.detach(), target_h * self.robot_dim)
                ch["robot_loss"] += float(loss.detach())
                ch["n_robot"] += 1
            else:
                a_unit, logp = self.adversary.sample(b["obs"], self.rng)
                _, a_a = self._adv_to_full(a_unit, b["low"], b["high"])
                with _Frozen(self._params["critic"]):
                    q1, q2 = self.critic(b["obs"], b["a_r"], a_a)
                    loss = (-torch.minimum(q1, q2) + self._alpha("adversary") * logp).mean()
                    self._step_opt("adversary", loss, self._params["adversary"])
                self._update_alpha("adversary", logp.detach(), target_h * self.adv_dim)
                ch["adversary_loss"] += float(loss.detach())
                ch["n_adversary"] += 1

        with torch.no_grad():
            torch._foreach_lerp_(self._params["critic_target"], self._params["critic"], c.tau)
        self.grad_steps += 1

    @torch.no_grad()
    def _greedy_targets(self, obs: Tensor, a_a: Tensor) -> tuple[Tensor, Tensor]:
        """(best (n, d), improves (n,)): per row, the grid robot torque (unit box) with the lowest
        max(Q1, Q2) against the adversary action a_a (unit box), and whether it beats the actor's
        mean by more than greedy_actor_gap (see SolverConfig.greedy_actor_weight)."""
        c = self.cfg
        axis = torch.linspace(-0.95, 0.95, c.greedy_actor_grid, device=obs.device)
        grid = torch.cartesian_prod(*[axis] * self.robot_dim).reshape(-1, self.robot_dim)
        n, k = obs.shape[0], grid.shape[0]
        q1, q2 = self.critic(obs.repeat_interleave(k, 0), grid.repeat(n, 1), a_a.repeat_interleave(k, 0))
        best_q, best = torch.maximum(q1, q2).view(n, k).min(1)
        q_mean = torch.maximum(*self.critic(obs, self.robot.deterministic(obs), a_a))
        return grid[best], best_q < q_mean - c.greedy_actor_gap

    def _backup(self, l: Tensor, g: Tensor, q_next: Tensor, terminal: Tensor, gamma: float) -> Tensor:
        """The configured critic target of stored margins (shaped, if asked) and a next-state value."""
        c = self.cfg
        return reach_avoid_target(shape_margin(l, c.margin_shaping), shape_margin(g, c.margin_shaping), q_next,
                                  terminal, gamma, c.terminal_margin, c.failure_penalty, c.propagate_failure)

    def _chains(self, idx: Tensor, mean_row: Tensor) -> tuple[Tensor, Tensor]:
        """Each sampled row's chain: the ring rows of its environment's next steps (B, n) and how
        many of them count (B,): all n for a mean-acting row, fewer where its episode ended or the
        newest data stops, 1 for every other row. An environment's rows lie n_envs apart, since
        each batched step writes one row per environment in order."""
        n, cap = self.cfg.mean_rows_n_step, self.buffer.capacity
        j = torch.arange(n, device=idx.device)
        rows = (idx[:, None] + j * self.cfg.n_envs) % cap
        written = j * self.cfg.n_envs <= self.buffer.rows_after(idx)[:, None]
        done = self.buffer.data["done"][rows].long()
        ended_before = (done.cumsum(1) - done) > 0  # an earlier step of the chain ended its episode
        counts = written & ~ended_before & (mean_row[:, None] | (j == 0))
        return rows, counts.long().cumprod(1).sum(1)

    def _chain_backup(self, rows: Tensor, length: Tensor, q_boot: Tensor, gamma: float) -> Tensor:
        """The reach-avoid backup composed from the last counted step of each chain to its first,
        bootstrapped on ``q_boot`` at the last counted step's next state (one-step where length 1)."""
        data = self.buffer.data
        y = q_boot
        for j in reversed(range(rows.shape[1])):
            r = rows[:, j]
            y_j = self._backup(data["l"][r], data["g"][r], y, data["terminal"][r], gamma)
            y = torch.where(j < length, y_j, y)
        return y

    def _update_alpha(self, who: str, logp: Tensor, target_entropy: float) -> None:
        if not self.cfg.learn_alpha:
            return
        loss = -(self.log_alpha[who] * (logp + target_entropy)).mean()
        self._step_opt(f"alpha_{who}", loss, [self.log_alpha[who]])

    # ------------------------------------------------------------------ leaderboard
    @torch.no_grad()
    def evaluate(self, adversaries: list[SquashedGaussianActor | None], n_envs: int | None = None,
                 steps: int | None = None, seed: int = 0,
                 robot: SquashedGaussianActor | None = None) -> list[dict]:
        """Paired deterministic rollouts of the robot (default: the current one) vs each adversary
        (None = uniform random).

        Returns, per adversary, the fractions of episodes that succeed (reach the target before
        any failure), fail, or time out.  All adversaries start from the same states.
        """
        robot = self.robot if robot is None else robot
        if self.game is None:
            raise ValueError("evaluate() needs a game; pass game= to load()")
        game, k = self.game, len(adversaries)
        n = int(n_envs or self.cfg.eval_envs)
        steps = int(steps or self.cfg.eval_steps or game.max_steps)
        gen = torch.Generator().manual_seed(seed)
        s = game.reset(n, gen).repeat(k, 1)
        rand = torch.Generator(device=self.device).manual_seed(seed + 1)
        outcome = torch.zeros(n * k, dtype=torch.long, device=self.device)  # 0 run, 1 success, 2 fail
        for _ in range(steps + 1):
            l, g = game.target_margin(s).to(self.device), game.failure_margin(s).to(self.device)
            live = outcome == 0
            outcome[live & (g > 0)] = 2
            outcome[live & (g <= 0) & (l <= 0)] = 1
            if not (outcome == 0).any():
                break
            obs = game.observe(s).to(self.device, torch.float32)
            lo, hi = [t.to(self.device, torch.float32) for t in game.adversary_box(s)]
            u_r = to_box(robot.deterministic(obs), self.robot_low, self.robot_high)
            a = torch.empty(n * k, self.adv_dim, device=self.device)
            for i, adv in enumerate(adversaries):
                sl = slice(i * n, (i + 1) * n)
                a[sl] = (2 * torch.rand(n, self.adv_dim, generator=rand, device=self.device) - 1) \
                    if adv is None else adv.deterministic(obs[sl])
            s = game.step(s, u_r, to_box(a, lo, hi))
        res = []
        for i in range(k):
            o = outcome[i * n:(i + 1) * n]
            res.append({"success": float((o == 1).float().mean()), "failure": float((o == 2).float().mean()),
                        "timeout": float((o == 0).float().mean())})
        return res

    def _update_leaderboard(self) -> dict:
        """Score the current adversary and every member against the current robot; keep the strongest."""
        snap = copy.deepcopy(self.adversary).requires_grad_(False)
        cands = self._lb_modules + [snap]
        borns = [m["born"] for m in self.leaderboard] + [self.grad_steps]
        res = self.evaluate(cands, seed=self.cfg.seed * 1_000_003 + self.eval_count)
        self.eval_count += 1
        scores = [r["success"] for r in res]
        order = sorted(range(len(cands)), key=lambda i: (scores[i], -borns[i]))[: self.cfg.leaderboard_size]
        order.sort(key=lambda i: borns[i])  # keep slots in age order (stable ids for state dicts)
        self.leaderboard = [{"score": scores[i], "born": borns[i]} for i in order]
        self._lb_modules = [cands[i] for i in order]
        self._draw_adversaries(torch.arange(self.cfg.n_envs))
        return {"success_vs_current": scores[-1], "success_vs_leaderboard_min": min(scores),
                # the deterministic robot's other outcomes against the current adversary: a hovering
                # or waiting mean shows up as timeouts
                "failure_vs_current": res[-1]["failure"], "timeout_vs_current": res[-1]["timeout"],
                "success_vs_leaderboard_mean": sum(scores) / len(scores),
                "leaderboard": [(m["born"], round(m["score"], 4)) for m in self.leaderboard]}

    def robot_candidates(self) -> list[tuple[int, SquashedGaussianActor]]:
        """(gradient step, robot actor) for every kept snapshot and then the current robot, oldest first."""
        kept = [(m["born"], m["actor"]) for m in self.robot_snapshots if m["born"] != self.grad_steps]
        return kept + [(self.grad_steps, self.robot)]

    @torch.no_grad()
    def select_robot_snapshot(self, n_envs: int | None = None, seed: int | None = None) -> tuple[dict, SquashedGaussianActor]:
        """Score every robot candidate (the snapshots and the current robot) against one adversary set
        (uniform random, the leaderboard members, the current adversary unless it is one of them) from
        the same start states;
        return the record and the best candidate's network (mean of success - failure; ties: the latest).
        The solver itself is not changed (see SolverConfig.select_robot)."""
        cands = self.robot_candidates()
        advs: list[SquashedGaussianActor | None] = [None, *self._lb_modules]
        adv_names = ["uniform"] + [f"leaderboard@{m['born']}" for m in self.leaderboard]
        # the final adversary, unless it is a member unchanged (a schedule that ends on a robot block):
        # counting one network twice would weigh it double in the score
        if not any(_same_weights(self.adversary, m) for m in self._lb_modules):
            advs.append(self.adversary)
            adv_names.append(f"final@{self.grad_steps}")
        n = int(n_envs or self.cfg.select_envs or self.cfg.eval_envs)
        seed = self.cfg.seed * 1_000_003 + 999_999 if seed is None else int(seed)
        rows = []
        for born, actor in cands:
            res = self.evaluate(advs, n_envs=n, seed=seed, robot=actor)
            rows.append({"born": born, "score": sum(r["success"] - r["failure"] for r in res) / len(res),
                         "success": [round(r["success"], 4) for r in res],
                         "failure": [round(r["failure"], 4) for r in res],
                         "timeout": [round(r["timeout"], 4) for r in res]})
        best = max(range(len(rows)), key=lambda i: (rows[i]["score"], rows[i]["born"]))
        record = {"adversaries": adv_names, "envs_per_pair": n, "seed": seed,
                  "candidates": rows, "chosen_born": rows[best]["born"], "final_born": self.grad_steps}
        return record, cands[best][1]

    def average_robot_snapshots(self, k: int) -> tuple[dict, SquashedGaussianActor]:
        """The weight average of the last ``k`` robot candidates (the latest snapshots and the current
        robot) and its record; the solver itself is not changed (see SolverConfig.average_robot)."""
        cands = self.robot_candidates()
        if not 2 <= k <= len(cands):
            raise ValueError(f"averaging {k} robots needs at least {k} candidates; this run has {len(cands)} "
                             "(train with --select-robot or --average-robot to keep one per robot block)")
        last = cands[-k:]
        return {"k": k, "averaged_borns": [b for b, _ in last]}, average_weights([a for _, a in last])

    # ------------------------------------------------------------------ training loop
    def train(self, until: int | None = None, *, log_path: str | os.PathLike | None = None,
              checkpoint_path: str | os.PathLike | None = None,
              callback: Callable[[dict], None] | None = None, progress: bool = True) -> list[dict]:
        """Train to the end of the schedule (or to gradient step ``until``); returns the log records.

        Logging, checkpoints and ``until`` take effect at batched-env-step boundaries, so a run
        stopped at ``until`` and resumed from its checkpoint ends bitwise equal to an uninterrupted
        run (CPU, same thread count), log records included (wall times aside).  A checkpoint is
        written at the end whenever ``checkpoint_path`` is given.
        """
        c = self.cfg
        if not self._train_ready:
            self._init_training()
        stop = c.total_steps if until is None else min(int(until), c.total_steps)
        records: list[dict] = []
        t0 = time.perf_counter()
        wall0 = self.wall_time
        next_log = (self.grad_steps // c.log_every + 1) * c.log_every
        next_ckpt = ((self.grad_steps // c.checkpoint_every + 1) * c.checkpoint_every
                     if c.checkpoint_every else None)
        bar = tqdm(total=c.total_steps, initial=self.grad_steps, desc="reach-avoid", unit="step",
                   disable=not (progress and sys.stderr.isatty()))
        try:
            while self.buffer.size < c.learning_starts:
                self._collect(None)
            while self.grad_steps < stop:
                self._collect(self.phase_at(self.grad_steps))
                for _ in range(c.updates_per_iter):
                    if self.grad_steps >= c.total_steps:
                        break
                    t_up = time.perf_counter()
                    if self._robot_snapshot_due(self.grad_steps):
                        self.robot_snapshots.append({"born": self.grad_steps,
                                                     "actor": copy.deepcopy(self.robot).requires_grad_(False)})
                    if self._leaderboard_due(self.grad_steps):
                        self._last_eval = self._update_leaderboard()
                        t_eval, t_up = t_up, time.perf_counter()
                        self.time_split["evaluate"] += t_up - t_eval
                    self._update(self.phase_at(self.grad_steps))
                    self.time_split["update"] += time.perf_counter() - t_up
                    bar.update(1)
                self.wall_time = wall0 + time.perf_counter() - t0
                if self.grad_steps >= next_log or self.grad_steps >= c.total_steps:
                    if self._chunk["n_critic"]:
                        rec = self._log_record(self._last_eval)
                        records.append(rec)
                        if log_path is not None:
                            append_jsonl(log_path, rec)
                        if callback is not None:
                            callback(rec)
                        bar.set_postfix(critic=f"{rec['critic_loss']:.3g}", gamma=f"{rec['gamma']:.4f}")
                    next_log = (self.grad_steps // c.log_every + 1) * c.log_every
                if next_ckpt is not None and self.grad_steps >= next_ckpt and checkpoint_path is not None:
                    self.save(checkpoint_path)
                    next_ckpt = (self.grad_steps // c.checkpoint_every + 1) * c.checkpoint_every
        finally:
            bar.close()
        if checkpoint_path is not None:
            self.save(checkpoint_path)
        return records

    def _log_record(self, last_eval: dict) -> dict:
        ch, self._chunk = self._chunk, self._new_chunk()
        ends = max(ch["episodes"], 1)
        rec = {
            "grad_steps": self.grad_steps, "env_steps": self.env_steps,
            "phase": self.phase_at(max(self.grad_steps - 1, 0)),
            "critic_loss": ch["critic_loss"] / max(ch["n_critic"], 1),
            "q_mean": ch["q_mean"] / max(ch["n_critic"], 1),
            "robot_actor_loss": ch["robot_loss"] / ch["n_robot"] if ch["n_robot"] else None,
            "greedy_share": ch["greedy_share"] / ch["n_robot"] if ch["n_robot"] else None,
            "adversary_actor_loss": ch["adversary_loss"] / ch["n_adversary"] if ch["n_adversary"] else None,
            "gamma": gamma_at(self.cfg, self.grad_steps),
            "alpha_robot": float(self._alpha("robot")), "alpha_adversary": float(self._alpha("adversary")),
            "train_episodes": ch["episodes"], "train_success_frac": ch["successes"] / ends,
            "train_failure_frac": ch["failures"] / ends, "train_timeout_frac": ch["timeouts"] / ends,
            "wall_time_s": round(self.wall_time, 3),
            "time_split_s": self.time_breakdown(),
        }
        rec.update(last_eval)
        return rec

    def time_breakdown(self) -> dict[str, float]:
        """Cumulative seconds per part of training: act, env, update, evaluate. Where the game keeps
        its own `timers` (e.g. predictor and plan), env is split into those and the rest,
        "simulate"; only their time inside env steps counts (a compile at the first reset, or
        the game's share of leaderboard evaluations, stays out of them)."""
        out = dict(self.time_split)
        parts = {k[len("env."):]: out.pop(k) for k in list(out) if k.startswith("env.")}
        if parts:
            env = out.pop("env")
            out.update(parts)
            out["simulate"] = env - sum(parts.values())
        return {k: round(v, 3) for k, v in out.items()}

    # ------------------------------------------------------------------ public queries
    def _check_obs(self, obs: Tensor) -> Tensor:
        return _check_tensor("obs", obs, (None, self.obs_dim)).to(self.device, torch.float32)

    def _check_adv_box(self, obs: Tensor, low: Tensor | None, high: Tensor | None) -> tuple[Tensor, Tensor]:
        n = obs.shape[0]
        if low is None and high is None:
            return self.adv_low.expand(n, -1), self.adv_high.expand(n, -1)
        if low is None or high is None:
            raise ValueError("pass both low and high, or neither")
        low = _check_tensor("low", low, (n, self.adv_dim)).to(self.device, torch.float32)
        high = _check_tensor("high", high, (n, self.adv_dim)).to(self.device, torch.float32)
        if (low > high).any():
            raise ValueError("low must be <= high elementwise")
        return low, high

    @torch.no_grad()
    def robot_policy(self, obs: Tensor, deterministic: bool = True,
                     generator: torch.Generator | None = None) -> Tensor:
        """Robot action (n, robot_action_dim) in its physical box."""
        obs = self._check_obs(obs)
        a = self.robot.deterministic(obs) if deterministic else self.robot.sample(obs, generator)[0]
        return to_box(a, self.robot_low, self.robot_high)

    @torch.no_grad()
    def adversary_policy(self, obs: Tensor, low: Tensor, high: Tensor, deterministic: bool = True,
                         generator: torch.Generator | None = None) -> Tensor:
        """Adversary action (n, adversary_action_dim), projected into the per-state box [low, high]."""
        obs = self._check_obs(obs)
        low, high = self._check_adv_box(obs, low, high)
        a = self.adversary.deterministic(obs) if deterministic else self.adversary.sample(obs, generator)[0]
        return to_box(a, low, high)

    @torch.no_grad()
    def value(self, obs: Tensor, u_robot: Tensor, u_adv: Tensor) -> Tensor:
        """Q(obs, u_R, u_A) (n,), the larger (conservative) twin; physical actions."""
        obs = self._check_obs(obs)
        n = obs.shape[0]
        u_r = _check_tensor("u_robot", u_robot, (n, self.robot_dim)).to(self.device, torch.float32)
        u_a = _check_tensor("u_adv", u_adv, (n, self.adv_dim)).to(self.device, torch.float32)
        q1, q2 = self.critic(obs, from_box(u_r, self.robot_low, self.robot_high),
                             from_box(u_a, self.adv_low, self.adv_high))
        return torch.maximum(q1, q2)

    @torch.no_grad()
    def state_value(self, obs: Tensor, low: Tensor | None = None, high: Tensor | None = None) -> Tensor:
        """V(obs) (n,): Q at the deterministic robot and adversary actions (box: given or full)."""
        obs = self._check_obs(obs)
        low, high = self._check_adv_box(obs, low, high)
        u_r = to_box(self.robot.deterministic(obs), self.robot_low, self.robot_high)
        u_a = to_box(self.adversary.deterministic(obs), low, high)
        return self.value(obs, u_r, u_a)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        sd: dict[str, Any] = {
            "format": CHECKPOINT_FORMAT,
            "config": asdict(self.cfg),
            "dims": self.dims,
            "nets": {"critic": self.critic.state_dict(), "critic_target": self.critic_target.state_dict(),
                     "robot": self.robot.state_dict(), "adversary": self.adversary.state_dict()},
            "log_alpha": {k: v.detach().clone() for k, v in self.log_alpha.items()},
            "optim": {k: o.state_dict() for k, o in self.opt.items()},
            "leaderboard": [dict(m, actor=a.state_dict()) for m, a in zip(self.leaderboard, self._lb_modules)],
            "robot_snapshots": [{"born": m["born"], "actor": m["actor"].state_dict()} for m in self.robot_snapshots],
            "robot_ema": None if self.robot_ema is None else self.robot_ema.state_dict(),
            "counters": {"grad_steps": self.grad_steps, "env_steps": self.env_steps,
                         "wall_time": self.wall_time, "eval_count": self.eval_count,
                         "time_split": dict(self.time_split),
                         "game_timers": dict(getattr(self.game, "timers", None) or {})},
            "train": None,
        }
        if self._train_ready:
            sd["train"] = {
                "rng": self.rng.get_state(), "env_rng": self.env_rng.get_state(),
                "env_state": self.env_state, "env_t": self.env_t, "env_adv": self.env_adv,
                "reset_pool": self._pool,
                "chunk": dict(self._chunk), "last_eval": json.dumps(self._last_eval),
                "buffer": self.buffer.state_dict() if self.cfg.checkpoint_buffer else None,
            }
        return sd

    def save(self, path: str | os.PathLike, training_state: bool = True) -> None:
        """Write a checkpoint atomically; ``training_state=False`` keeps only what queries need."""
        sd = self.state_dict()
        if not training_state:  # no optimisers, replay buffer or environment states
            sd["optim"], sd["train"] = None, None
        atomic_torch_save(sd, path)

    @classmethod
    def load(cls, path: str | os.PathLike, game: ReachAvoidGame | None = None,
             device: str | None = None) -> "ReachAvoidSolver":
        """Load a checkpoint; with ``game`` the run can continue via ``train()`` (resume)."""
        path = Path(path)
        if not path.is_file():
            raise CheckpointError(f"no reach-avoid checkpoint at {path}")
        try:
            sd = torch.load(path, map_location=device or "cpu", weights_only=True)
        except Exception as e:  # truncated / not a torch file
            raise CheckpointError(f"cannot read reach-avoid checkpoint {path} (truncated or corrupt?): {e}") from e
        if not isinstance(sd, dict) or sd.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint")
        cfg_d = dict(sd["config"])
        known = {f.name for f in dataclasses.fields(SolverConfig)}
        unknown = set(cfg_d) - known
        if unknown:
            raise CheckpointError(f"{path}: unknown config fields {sorted(unknown)}")
        if device is not None:
            cfg_d["device"] = device
        cfg = SolverConfig(**cfg_d)
        self = cls(game, cfg, _dims=sd["dims"])
        if game is not None:
            for k in ("obs_dim", "robot_dim", "adv_dim"):
                if self.dims[k] != sd["dims"][k]:
                    raise ValueError(f"{path}: game {k}={self.dims[k]} but checkpoint has {sd['dims'][k]}")
        for name, net in (("critic", self.critic), ("critic_target", self.critic_target),
                          ("robot", self.robot), ("adversary", self.adversary)):
            net.load_state_dict(sd["nets"][name])
        with torch.no_grad():
            for k, v in sd["log_alpha"].items():
                self.log_alpha[k].copy_(v)
        if sd.get("optim") is not None:  # policy-only exports carry no optimiser state
            for k, o in self.opt.items():
                o.load_state_dict(sd["optim"][k])
        self.leaderboard, self._lb_modules = [], []
        for m in sd["leaderboard"]:
            a = copy.deepcopy(self.adversary)
            a.load_state_dict(m["actor"])
            self._lb_modules.append(a.requires_grad_(False))
            self.leaderboard.append({"score": float(m["score"]), "born": int(m["born"])})
        for m in sd.get("robot_snapshots", []):  # absent in checkpoints from before select_robot
            a = copy.deepcopy(self.robot)
            a.load_state_dict(m["actor"])
            self.robot_snapshots.append({"born": int(m["born"]), "actor": a.requires_grad_(False)})
        if sd.get("robot_ema") is not None:  # absent before ema_robot, None until its first step
            self.robot_ema = copy.deepcopy(self.robot).requires_grad_(False)
            self.robot_ema.load_state_dict(sd["robot_ema"])
        cnt = sd["counters"]
        self.grad_steps, self.env_steps = int(cnt["grad_steps"]), int(cnt["env_steps"])
        self.wall_time, self.eval_count = float(cnt["wall_time"]), int(cnt["eval_count"])
        self.time_split.update(cnt.get("time_split", {}))
        if game is not None and getattr(game, "timers", None) is not None:
            game.timers.update(cnt.get("game_timers", {}))
        tr = sd["train"]
        if game is not None and tr is not None:
            if tr["buffer"] is None:
                raise CheckpointError(f"{path} has no replay buffer (checkpoint_buffer=False); cannot resume")
            self._init_training()
            self.rng.set_state(tr["rng"])
            self.env_rng.set_state(tr["env_rng"])
            self.env_state, self.env_t, self.env_adv = tr["env_state"], tr["env_t"], tr["env_adv"]
            self._pool = tr.get("reset_pool")  # absent in checkpoints from before the pool
            self._chunk = dict(tr["chunk"])
            self._last_eval = json.loads(tr["last_eval"])
            self.buffer.load_state_dict(tr["buffer"])
            self._refresh_cache()
        return self

    @classmethod
    def resume(cls, path: str | os.PathLike, game: ReachAvoidGame) -> "ReachAvoidSolver":
        """Load an interrupted run to continue it with ``train()``."""
        return cls.load(path, game=game)

    def extend(self, steps: int) -> None:
        """Lengthen the alternating phase by ``steps``. Nothing before the old end depends on the
        schedule's length, so a run extended and resumed ends exactly where a run scheduled that
        long from the start would (a test checks this)."""
        if steps <= 0:
            raise ValueError(f"extend needs a positive number of gradient steps, got {steps}")
        self.cfg = dataclasses.replace(self.cfg, alternate_steps=self.cfg.alternate_steps + int(steps))


# ---------------------------------------------------------------------- micro-benchmark
class _LinearGame:
    """A synthetic stable linear game used only by ``benchmark_update_speed``."""

    def __init__(self, obs_dim: int, robot_dim: int, adv_dim: int, max_steps: int = 150) -> None:
        self.obs_dim, self.robot_action_dim, self.adversary_action_dim = obs_dim, robot_dim, adv_dim
        self.max_steps = max_steps
        g = torch.Generator().manual_seed(0)
        self.A = torch.eye(obs_dim) * 0.99 + 0.01 * torch.randn(obs_dim, obs_dim, generator=g)
        self.B = 0.1 * torch.randn(robot_dim, obs_dim, generator=g)
        self.D = 0.1 * torch.randn(adv_dim, obs_dim, generator=g)

    def robot_box(self):
        return -torch.ones(self.robot_action_dim), torch.ones(self.robot_action_dim)

    def adversary_full_box(self):
        return -torch.ones(self.adversary_action_dim), torch.ones(self.adversary_action_dim)

    def adversary_box(self, state):
        lo, hi = self.adversary_full_box()
        return lo.expand(state.shape[0], -1), hi.expand(state.shape[0], -1)

    def reset(self, n, generator):
        return torch.randn(n, self.obs_dim, generator=generator)

    def step(self, state, u_robot, u_adv):
        return state @ self.A + u_robot @ self.B + u_adv @ self.D

    def observe(self, state):
        return state

    def target_margin(self, state):
        return state[:, 0].abs() - 0.05

    def failure_margin(self, state):
        return state[:, 1].abs() - 3.0


def benchmark_update_speed(obs_dim: int = 24, robot_dim: int = 2, adv_dim: int = 2, hidden: int = 256,
                           depth: int = 4, batch_size: int = 256, n_envs: int = 256,
                           n_updates: int = 200, n_collect: int = 50, device: str = "cpu") -> dict:
    """Measure gradient steps/s (critic + one actor + temperature) and env steps/s (batched act+step)."""
    cfg = SolverConfig(hidden=hidden, depth=depth, batch_size=batch_size, n_envs=n_envs,
                       buffer_size=max(batch_size, n_envs) * 64, learning_starts=0, actor_every=1,
                       pretrain_robot_steps=0, pretrain_adversary_steps=0, alternate_steps=10**9,
                       adversary_block=10**9, robot_block=1, device=device)
    s = ReachAvoidSolver(_LinearGame(obs_dim, robot_dim, adv_dim), cfg)
    s._init_training()
    for _ in range(max(2, cfg.buffer_size // (4 * n_envs))):
        s._collect(None)
    for _ in range(10):
        s._update("alt_adversary")
    t = time.perf_counter()
    for i in range(n_updates):
        s._update("alt_adversary" if i % 2 else "alt_robot")
    upd = n_updates / (time.perf_counter() - t)
    t = time.perf_counter()
    for _ in range(n_collect):
        s._collect("alt_adversary")
    env = n_collect * n_envs / (time.perf_counter() - t)
    return {"grad_steps_per_s": upd, "env_steps_per_s": env, "obs_dim": obs_dim, "hidden": hidden,
            "depth": depth, "batch_size": batch_size, "n_envs": n_envs,
            "threads": torch.get_num_threads(), "device": device}
