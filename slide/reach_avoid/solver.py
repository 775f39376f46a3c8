"""ISAACS-style reach-avoid soft actor-critic for two-player games (robot minimises, adversary maximises).

The solver composes the package's parts: `config` (SolverConfig, the schedule), `state` (the
training state, `TrainState`: networks, optimisers, counters, the training environments),
`collection` (stepping the batch of training environments), `buffer` (the replay ring), `targets`
(the backup), `leaderboard` (paired rollouts, the adversary leaderboard, the robot's weight
average), `checkpoint` (training checkpoints and policy exports), `queries` (what deployment calls)
and `update` (the gradient step on the batched twin critic of `stacked`;
`comparisons.bench.reference` keeps the plain per-network step it matches). Here: the facade that
holds a `TrainState` with its config and game, and the training loop. Conventions (paper
Sec. III-IV):

* critic targets are formed in `targets.py` (terminal handling, shaping, n-step chains), with
  ``Q'`` the twin reduction (default: the larger, conservative for the minimising robot) of the
  target critic at the next state, next actions drawn from the current actors.
* both actors observe the state only (simultaneous moves, as the paper's π_H(x_e)).
* actor losses: robot ``max(Q1, Q2) + α_R log π_R`` (it minimises the pessimistic Q); adversary
  ``-min(Q1, Q2) + α_A log π_A``; each uses the *other* player's action stored in the buffer (as
  ISAACS does), so the robot trains against the mix of adversaries that generated the data.
* schedule: (1) robot vs a uniformly random adversary, (2) adversary vs the frozen robot,
  (3) alternating blocks; after each adversary block the current adversary joins a leaderboard,
  and the robot's environments play the current adversary or a leaderboard member.
"""

from __future__ import annotations

import copy
import os
import sys
import time
from collections.abc import Callable
from typing import Any, Generic, TypeVar

import torch
from torch import Tensor
from tqdm import tqdm

from ..io import atomic_torch_save
from ..training_checks import check_finite_parameters, finite_scalar
from . import checkpoint, collection, leaderboard, targets, update
from .buffer import ReplayBuffer
from .checkpoint import CheckpointError
from .config import SolverConfig, cycle_start, gamma_at, phase_at
from .game import ReachAvoidGame
from .jsonl import append_jsonl
from .networks import SquashedGaussianActor
from .queries import PolicyQueries
from .stacked import StackedTwinCritic
from .state import EnvBatch, Spaces, TrainState, new_chunk, optimisers
from .targets import reach_avoid_target, shape_margin

__all__ = [
    "SolverConfig",
    "ReachAvoidSolver",
    "ReplayBuffer",
    "CheckpointError",
    "reach_avoid_target",
    "shape_margin",
    "gamma_at",
    "append_jsonl",
]

T = TypeVar("T")


def _game_dims(game: ReachAvoidGame) -> dict[str, Any]:
    """A game's sizes and action boxes, as the solver (and its checkpoints) keep them."""
    rl, rh = game.robot_box()
    al, ah = game.adversary_full_box()
    return {
        "obs_dim": int(game.obs_dim),
        "robot_dim": int(game.robot_action_dim),
        "adv_dim": int(game.adversary_action_dim),
        "max_steps": int(game.max_steps),
        "robot_low": rl.float(),
        "robot_high": rh.float(),
        "adv_low": al.float(),
        "adv_high": ah.float(),
    }


class _FromState(Generic[T]):
    """A solver attribute kept in its `TrainState` (read and written there)."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __get__(self, solver: ReachAvoidSolver | None, owner: type | None = None) -> T:
        if solver is None:  # on the class: the descriptor itself (for introspection and docs)
            return self  # type: ignore[return-value]
        return getattr(solver.state, self.name)

    def __set__(self, solver: ReachAvoidSolver, value: T) -> None:
        setattr(solver.state, self.name, value)


class _FromEnvs(_FromState[T]):
    """A solver attribute kept in its training environments (`EnvBatch`, once training started)."""

    def __get__(self, solver: ReachAvoidSolver | None, owner: type | None = None) -> T:
        if solver is None:
            return self  # type: ignore[return-value]
        return getattr(solver.state.training_envs(), self.name)

    def __set__(self, solver: ReachAvoidSolver, value: T) -> None:
        setattr(solver.state.training_envs(), self.name, value)


class ReachAvoidSolver(PolicyQueries):
    """Train and query a reach-avoid actor-critic on any ``ReachAvoidGame``: the facade of a
    `TrainState` (``state``) with its config (``cfg``) and game; the state's parts read as the
    solver's attributes (``solver.robot``, ``solver.grad_steps``, ``solver.buffer``, ...)."""

    # the twin critic's layout (reference.ReferenceSolver: networks.TwinCritic) and the Adam kernel
    # options of every optimiser (the fused kernel: the same arithmetic to rounding, fewer launches)
    critic_class: type = StackedTwinCritic
    adam_options: dict = {"fused": True}

    critic = _FromState[torch.nn.Module]("critic")
    critic_target = _FromState[torch.nn.Module]("critic_target")
    robot = _FromState[SquashedGaussianActor]("robot")
    adversary = _FromState[SquashedGaussianActor]("adversary")
    log_alpha = _FromState[dict[str, Tensor]]("log_alpha")
    leaderboard = _FromState[list[dict]]("leaderboard")
    robot_snapshots = _FromState[list[dict]]("robot_snapshots")
    grad_steps = _FromState[int]("grad_steps")
    env_steps = _FromState[int]("env_steps")
    wall_time = _FromState[float]("wall_time")
    eval_count = _FromState[int]("eval_count")
    time_split = _FromState[dict[str, float]]("time_split")
    _lb_modules = _FromState[list[SquashedGaussianActor]]("lb_modules")
    _params = _FromState[dict[str, list[Tensor]]]("params")
    _chunk = _FromState[dict[str, float]]("chunk")
    _last_eval = _FromState[dict]("last_eval")
    buffer = _FromEnvs[ReplayBuffer]("buffer")
    rng = _FromEnvs[torch.Generator]("rng")
    env_rng = _FromEnvs[torch.Generator]("env_rng")
    env_state = _FromEnvs[Tensor]("states")
    env_t = _FromEnvs[Tensor]("t")
    env_adv = _FromEnvs[Tensor]("adv")
    _pool = _FromEnvs["list[Tensor] | None"]("pool")
    _obs = _FromEnvs[Tensor]("obs")

    def __init__(
        self, game: ReachAvoidGame | None, config: SolverConfig | None = None, *, _dims: dict | None = None
    ) -> None:
        cfg = config or SolverConfig()
        cfg.validate()
        self.cfg = cfg
        self.game = game
        self.device = torch.device(cfg.device)
        self.dims = dims = _game_dims(game) if game is not None else _dims
        if dims is None:
            raise ValueError("ReachAvoidSolver needs a game (or a checkpoint via load())")
        sp = Spaces.from_dims(dims, self.device)
        self.obs_dim, self.robot_dim, self.adv_dim = sp.obs_dim, sp.robot_dim, sp.adv_dim
        self.robot_low, self.robot_high, self.adv_low, self.adv_high = (
            sp.robot_low,
            sp.robot_high,
            sp.adv_low,
            sp.adv_high,
        )
        self.state = TrainState.create(cfg, sp, self.critic_class, self.adam_options)

    @property
    def opt(self) -> dict[str, torch.optim.Adam]:
        """The optimisers, made at first use (state.optimisers)."""
        return optimisers(self.state, self.cfg)

    @property
    def _train_ready(self) -> bool:
        return self.state.envs is not None

    # ------------------------------------------------------------------ schedule
    def phase_at(self, step: int) -> str:
        """'robot' (pretrain), 'adversary' (pretrain), 'alt_adversary' or 'alt_robot' at a step."""
        return phase_at(self.cfg, step)

    # ------------------------------------------------------------------ the steps, on the state
    def _init_training(self) -> None:
        self.state.envs = collection.init_training(self.game, self.cfg, self.state.spaces)

    def _envs_and_game(self) -> tuple[EnvBatch, ReachAvoidGame]:
        if self.game is None:
            raise ValueError("this solver was loaded without a game; pass game= to load() to train")
        return self.state.training_envs(), self.game

    def _fresh_states(self, k: int) -> tuple[Tensor, list[Tensor] | None]:
        envs, game = self._envs_and_game()
        return collection.fresh_states(envs, game, self.cfg, self.device, k)

    def _adv_to_full(self, a_unit: Tensor, low: Tensor, high: Tensor) -> tuple[Tensor, Tensor]:
        return collection.adv_to_full(self.state.spaces, a_unit, low, high)

    def _uniform(self, n: int, d: int) -> Tensor:
        return collection.uniform(self.rng, n, d)

    def _collect(self, phase: str | None) -> None:
        """One batched env step: act, store n_envs transitions, reset finished envs in place."""
        _, game = self._envs_and_game()
        collection.collect(self.state, game, self.cfg, phase)

    def _alpha(self, who: str) -> Tensor:
        return self.state.alpha(who)

    def _step_opt(self, name: str, loss: Tensor, params: list) -> None:
        update.step_optimiser(self.state, self.cfg, name, loss, params)

    def _update(self, phase: str) -> None:
        """One gradient step: critic always; the phase's actor (and temperature) every actor_every
        (update.fast_update; comparisons.bench.reference.reference_update is the plain step it matches)."""
        update.fast_update(self.state, self.cfg, phase)

    def _backup(self, l: Tensor, g: Tensor, q_next: Tensor, terminal: Tensor, gamma: float) -> Tensor:
        return targets.backup(self.cfg, l, g, q_next, terminal, gamma)

    def _chains(self, idx: Tensor, mean_row: Tensor) -> tuple[Tensor, Tensor]:
        return targets.chains(self.buffer, self.cfg.mean_rows_n_step, self.cfg.n_envs, idx, mean_row)

    def _chain_backup(self, rows: Tensor, length: Tensor, q_boot: Tensor, gamma: float) -> Tensor:
        return targets.chain_backup(self.cfg, self.buffer, rows, length, q_boot, gamma)

    def _update_alpha(self, who: str, logp: Tensor, target_entropy: float) -> None:
        update.update_alpha(self.state, self.cfg, who, logp, target_entropy)

    # ------------------------------------------------------------------ leaderboard
    def evaluate(
        self,
        adversaries: list[SquashedGaussianActor | None],
        n_envs: int | None = None,
        steps: int | None = None,
        seed: int = 0,
        robot: SquashedGaussianActor | None = None,
    ) -> list[dict]:
        """Paired deterministic rollouts of the robot vs each adversary (see leaderboard.evaluate)."""
        return leaderboard.evaluate(self.state, self.game, self.cfg, adversaries, n_envs, steps, seed, robot)

    def robot_candidates(self) -> list[tuple[int, SquashedGaussianActor]]:
        """(gradient step, robot actor) for every kept snapshot and then the current robot, oldest first."""
        return leaderboard.robot_candidates(self.state)

    def average_robot_snapshots(self, k: int) -> tuple[dict, SquashedGaussianActor]:
        """The weight average of the last ``k`` robot candidates and its record (the solver is unchanged)."""
        return leaderboard.average_robot(self.state, k)

    # ------------------------------------------------------------------ training loop
    def train(
        self,
        until: int | None = None,
        *,
        log_path: str | os.PathLike | None = None,
        checkpoint_path: str | os.PathLike | None = None,
        callback: Callable[[dict], None] | None = None,
        progress: bool = True,
    ) -> list[dict]:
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
        next_ckpt = (self.grad_steps // c.checkpoint_every + 1) * c.checkpoint_every if c.checkpoint_every else None
        bar = tqdm(
            total=c.total_steps,
            initial=self.grad_steps,
            desc="reach-avoid",
            unit="step",
            disable=not (progress and sys.stderr.isatty()),
        )
        try:
            while self.buffer.size < c.learning_starts:
                self._collect(None)
            while self.grad_steps < stop:
                self._collect(self.phase_at(self.grad_steps))
                for _ in range(c.updates_per_iter):
                    if self.grad_steps >= c.total_steps:
                        break
                    self._gradient_step()
                    bar.update(1)
                self.wall_time = wall0 + time.perf_counter() - t0
                if self.grad_steps >= next_log or self.grad_steps >= c.total_steps:
                    if self._chunk["n_critic"]:
                        records.append(self._log(log_path, callback, bar))
                    next_log = (self.grad_steps // c.log_every + 1) * c.log_every
                if next_ckpt is not None and self.grad_steps >= next_ckpt and checkpoint_path is not None:
                    self._timed_save(checkpoint_path)
                    next_ckpt = (self.grad_steps // c.checkpoint_every + 1) * c.checkpoint_every
            if checkpoint_path is not None:
                self._timed_save(checkpoint_path)
        finally:
            bar.close()
            self.wall_time = wall0 + time.perf_counter() - t0
        return records

    def _gradient_step(self) -> None:
        """One gradient step of the schedule, with the robot snapshot and leaderboard update due at it."""
        st, c = self.state, self.cfg
        t_up = time.perf_counter()
        if c.average_robot > 0 and cycle_start(c, st.grad_steps):  # an adversary block starts: keep the robot
            st.robot_snapshots.append({"born": st.grad_steps, "actor": copy.deepcopy(st.robot).requires_grad_(False)})
        if cycle_start(c, st.grad_steps, c.adversary_block):
            st.last_eval = leaderboard.update_leaderboard(st, self.game, c)
            t_eval, t_up = t_up, time.perf_counter()
            st.time_split["evaluate"] += t_up - t_eval
        self._update(phase_at(c, st.grad_steps))
        st.time_split["update"] += time.perf_counter() - t_up

    def _log(self, log_path: str | os.PathLike | None, callback: Callable[[dict], None] | None, bar) -> dict:
        """The log record of the steps since the last one: appended to `log_path`, passed to `callback`."""
        t_log = time.perf_counter()
        rec = self._log_record(self._last_eval)
        if log_path is not None:
            append_jsonl(log_path, rec)
        if callback is not None:
            callback(rec)
        bar.set_postfix(critic=f"{rec['critic_loss']:.3g}", gamma=f"{rec['gamma']:.4f}")
        self.time_split["log"] += time.perf_counter() - t_log
        return rec

    def _timed_save(self, path: str | os.PathLike) -> None:
        """A training checkpoint, its seconds counted in time_split["checkpoint"] (a checkpoint
        holds the counts up to its start, as it holds the wall time)."""
        t = time.perf_counter()
        self.save(path)
        self.time_split["checkpoint"] += time.perf_counter() - t

    def _log_record(self, last_eval: dict) -> dict:
        ch, self.state.chunk = self.state.chunk, new_chunk()
        ends = max(ch["episodes"], 1)
        rec = {
            "grad_steps": self.grad_steps,
            "env_steps": self.env_steps,
            "phase": self.phase_at(max(self.grad_steps - 1, 0)),
            "critic_loss": ch["critic_loss"] / max(ch["n_critic"], 1),
            "q_mean": ch["q_mean"] / max(ch["n_critic"], 1),
            "robot_actor_loss": ch["robot_loss"] / ch["n_robot"] if ch["n_robot"] else None,
            "adversary_actor_loss": ch["adversary_loss"] / ch["n_adversary"] if ch["n_adversary"] else None,
            "gamma": gamma_at(self.cfg, self.grad_steps),
            "alpha_robot": finite_scalar(self._alpha("robot"), "robot temperature", f"gradient step {self.grad_steps}"),
            "alpha_adversary": finite_scalar(
                self._alpha("adversary"), "adversary temperature", f"gradient step {self.grad_steps}"
            ),
            "train_episodes": ch["episodes"],
            "train_success_frac": ch["successes"] / ends,
            "train_failure_frac": ch["failures"] / ends,
            "train_timeout_frac": ch["timeouts"] / ends,
            "wall_time_s": round(self.wall_time, 3),
            "time_split_s": self.time_breakdown(),
        }
        rec.update(last_eval)
        return rec

    def time_breakdown(self) -> dict[str, float]:
        """Cumulative seconds per part of training, summing to the training's wall time: act and env
        (collection: actor sampling, the game), update (gradient steps), evaluate (leaderboard
        evaluations), checkpoint, log, and other (the loop's own time, the rest of ``wall_time``).
        Where the game keeps its own `timers` (e.g. predictor and plan), env is split into those
        and the rest, "simulate"; only their time inside env steps counts (a compile at the first
        reset, or the game's share of leaderboard evaluations, stays out of them)."""
        out = dict(self.time_split)
        parts = {k[len("env.") :]: out.pop(k) for k in list(out) if k.startswith("env.")}
        if parts:
            env = out.pop("env")
            out.update(parts)
            out["simulate"] = env - sum(parts.values())
        out["other"] = self.wall_time - sum(out.values())
        return {k: round(v, 3) for k, v in out.items()}

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """The complete training state (checkpoint.training_state)."""
        return checkpoint.training_state(self.state, self.cfg, self.game)

    def save(self, path: str | os.PathLike, training_state: bool = True) -> None:
        """Write a checkpoint atomically; ``training_state=False`` writes the policy export instead.
        Non-finite weights or temperatures are refused (TrainingDiverged), so a good checkpoint is never
        replaced by a diverged one."""
        check_finite_parameters(
            {"critic": self.critic, "critic_target": self.critic_target, "robot": self.robot}
            | {"adversary": self.adversary, "temperatures": list(self.log_alpha.values())},
            f"gradient step {self.grad_steps} (writing {path})",
        )
        st, cfg, game = self.state, self.cfg, self.game
        sd = checkpoint.training_state(st, cfg, game) if training_state else checkpoint.policy_state(st, cfg, game)
        atomic_torch_save(sd, path)

    @classmethod
    def load(
        cls, path: str | os.PathLike, game: ReachAvoidGame | None = None, device: str | None = None
    ) -> ReachAvoidSolver:
        """Load a checkpoint or export; with ``game`` a training checkpoint continues via ``train()``."""
        return checkpoint.restore(cls, path, game, device)

    @classmethod
    def resume(cls, path: str | os.PathLike, game: ReachAvoidGame) -> ReachAvoidSolver:
        """Load an interrupted run to continue it with ``train()``."""
        return cls.load(path, game=game)

    def extend(self, steps: int) -> None:
        """Lengthen the alternating phase by ``steps``. Nothing before the old end depends on the
        schedule's length, so a run extended and resumed ends exactly where a run scheduled that
        long from the start would (a test checks this)."""
        if steps <= 0:
            raise ValueError(f"extend needs a positive number of gradient steps, got {steps}")
        self.cfg = self.cfg.replace(alternate_steps=self.cfg.alternate_steps + int(steps))
