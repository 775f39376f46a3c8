"""Data collection: the batch of training environments, stepped together, and what they store.

Each batched step the robot and the adversary act (both uniform in the warm-up; the robot's actor
against a uniform adversary in phase 1, against the current adversary or a leaderboard member in
the alternating phase), the game steps, every environment stores one transition (margins at the
state where it starts, see targets.py), and finished environments restart from fresh states. Each
environment's observation, margins and adversary box stay cached between steps (`EnvBatch`).
These functions take the training state whose networks, random generators and buffer they use,
the config and the game.
"""

from __future__ import annotations

import time

import torch
from torch import Tensor

from .buffer import ReplayBuffer
from .config import SolverConfig
from .game import ReachAvoidGame
from .leaderboard import draw_adversaries
from .networks import from_box, to_box
from .state import EnvBatch, Spaces, TrainState

__all__ = ["init_training", "collect", "fresh_states", "refresh_cache", "cache_rows", "adv_to_full", "uniform"]


def _buffer(cfg: SolverConfig, spaces: Spaces) -> ReplayBuffer:
    """The replay ring, one row per stored transition."""
    o, r, a = spaces.obs_dim, spaces.robot_dim, spaces.adv_dim
    f32 = torch.float32
    spec = {
        "obs": ((o,), f32),
        "a_r": ((r,), f32),
        "a_a": ((a,), f32),
        "l": ((), f32),
        "g": ((), f32),
        "terminal": ((), torch.bool),
        "next_obs": ((o,), f32),
        "low": ((a,), f32),
        "high": ((a,), f32),
        "next_low": ((a,), f32),
        "next_high": ((a,), f32),
        # the episode ended here (terminal or time limit); the robot played its actor's mean
        "done": ((), torch.bool),
        "mean_row": ((), torch.bool),
    }
    return ReplayBuffer(cfg.buffer_size, spec, device=cfg.device)


def init_training(game: ReachAvoidGame | None, cfg: SolverConfig, spaces: Spaces) -> EnvBatch:
    """The training environments at their first states, an empty buffer, the seeded generators."""
    if game is None:
        raise ValueError("this solver was loaded without a game; pass game= to load() to train")
    dev = spaces.device
    # actions, batches and leaderboard draws (on the solver's device); env resets (CPU, the game's)
    rng = torch.Generator(device=dev).manual_seed(cfg.seed + 1)
    env_rng = torch.Generator().manual_seed(cfg.seed + 2)
    buffer = _buffer(cfg, spaces)
    states = game.reset(cfg.n_envs, env_rng).to(dev)
    t = torch.zeros(cfg.n_envs, dtype=torch.long, device=dev)
    adv = torch.full((cfg.n_envs,), -1, dtype=torch.long, device=dev)
    obs, l, g, low, high = cache_rows(game, dev, states)
    return EnvBatch(buffer, rng, env_rng, states, t, adv, obs, l, g, low, high)


def cache_rows(game: ReachAvoidGame, device: torch.device, s: Tensor) -> list[Tensor]:
    """Observation, margins and adversary box of game states s, as EnvBatch caches them."""
    new = [game.observe(s), game.target_margin(s), game.failure_margin(s), *game.adversary_box(s)]
    return [t.to(device, torch.float32).clone() for t in new]


def refresh_cache(envs: EnvBatch, game: ReachAvoidGame, device: torch.device, rows: Tensor | None = None) -> None:
    """Cache the observation, margins and adversary box of the current env states (all rows or some)."""
    new = cache_rows(game, device, envs.states if rows is None else envs.states[rows])
    _set_cache(envs, rows, new)


def _set_cache(envs: EnvBatch, rows: Tensor | None, new: list[Tensor]) -> None:
    if rows is None:
        envs.obs, envs.l, envs.g, envs.low, envs.high = new
    else:
        for buf, t in zip((envs.obs, envs.l, envs.g, envs.low, envs.high), new):
            buf[rows] = t


def fresh_states(
    envs: EnvBatch, game: ReachAvoidGame, cfg: SolverConfig, device: torch.device, k: int
) -> tuple[Tensor, list[Tensor] | None]:
    """k fresh game states for finished environments, with their cache rows when they come from
    the pool (SolverConfig.reset_pool: game.reset's rows in order, refilled a pool at a time)."""
    if cfg.reset_pool == 0:
        return game.reset(k, envs.env_rng).to(device), None
    while envs.pool is None or envs.pool[0].shape[0] < k:
        s = game.reset(cfg.reset_pool, envs.env_rng).to(device)
        new = [s, *cache_rows(game, device, s)]
        envs.pool = new if envs.pool is None else [torch.cat(pair) for pair in zip(envs.pool, new)]
    taken = [t[:k] for t in envs.pool]
    envs.pool = [t[k:] for t in envs.pool]
    return taken[0], taken[1:]


def adv_to_full(spaces: Spaces, a_unit: Tensor, low: Tensor, high: Tensor) -> tuple[Tensor, Tensor]:
    """Squashed adversary output -> (physical action in its per-state box, critic-normalised)."""
    u = to_box(a_unit, low, high)
    return u, from_box(u, spaces.adv_low, spaces.adv_high)


def uniform(rng: torch.Generator, n: int, d: int) -> Tensor:
    """n uniform draws in [-1, 1]^d from `rng` (on its device)."""
    return 2.0 * torch.rand(n, d, generator=rng, device=rng.device) - 1.0


def _actions(state: TrainState, cfg: SolverConfig, phase: str | None) -> tuple[Tensor, Tensor, Tensor]:
    """The robot's normalised action, the adversary's squashed one and which rows played the mean."""
    envs, sp, n = state.training_envs(), state.spaces, cfg.n_envs
    obs, rng = envs.obs, envs.rng
    mean_row = torch.zeros(n, dtype=torch.bool, device=sp.device)
    if phase is None:  # warm-up: both players uniform
        a_r = uniform(rng, n, sp.robot_dim)
    else:
        a_r = state.robot.act(obs, rng)
        k = round(cfg.mean_action_share * n)
        if k:  # these environments play the deployed policy
            a_r[n - k :] = state.robot.deterministic(obs[n - k :])
            mean_row[n - k :] = True
    if phase is None or phase == "robot":
        a_a_unit = uniform(rng, n, sp.adv_dim)
    elif phase == "alt_robot":
        a_a_unit = torch.empty(n, sp.adv_dim, device=sp.device)
        for k in torch.unique(envs.adv).tolist():  # sorted: deterministic RNG order
            m = envs.adv == k
            actor = state.adversary if k < 0 else state.lb_modules[k]
            a_a_unit[m] = actor.act(obs[m], rng)
    else:
        a_a_unit = state.adversary.act(obs, rng)
    return a_r, a_a_unit, mean_row


def _count_outcomes(chunk: dict[str, float], envs: EnvBatch, terminal: Tensor, done: Tensor) -> None:
    """The log record's episode outcomes of the environments that finish this step."""
    chunk["episodes"] += int(done.sum())
    chunk["failures"] += int((envs.g > 0).sum())
    chunk["successes"] += int(((envs.l <= 0) & (envs.g <= 0)).sum())
    chunk["timeouts"] += int((done & ~terminal).sum())


def _advance(state: TrainState, game: ReachAvoidGame, cfg: SolverConfig, u_r: Tensor, u_a: Tensor) -> dict:
    """Step the game from the cached states and return the transitions (the cache moves on)."""
    envs, sp = state.training_envs(), state.spaces
    dev = sp.device
    next_state = game.step(envs.states, u_r, u_a)
    next_obs = game.observe(next_state).to(dev, torch.float32).clone()
    next_low, next_high = [t.to(dev, torch.float32).clone() for t in game.adversary_box(next_state)]
    terminal = (envs.l <= 0) | (envs.g > 0)
    envs.t += 1
    done = terminal | (envs.t >= game.max_steps)
    rows = {"obs": envs.obs, "a_r": from_box(u_r, sp.robot_low, sp.robot_high), "l": envs.l, "g": envs.g}
    rows |= {"terminal": terminal, "next_obs": next_obs, "low": envs.low, "high": envs.high}
    rows |= {"next_low": next_low, "next_high": next_high, "done": done}
    _count_outcomes(state.chunk, envs, terminal, done)
    envs.states = next_state
    envs.obs, envs.low, envs.high = next_obs, next_low, next_high
    envs.l = game.target_margin(next_state).to(dev, torch.float32).clone()
    envs.g = game.failure_margin(next_state).to(dev, torch.float32).clone()
    return rows


def _restart_finished(
    state: TrainState, game: ReachAvoidGame, cfg: SolverConfig, done: Tensor, phase: str | None
) -> None:
    """Finished environments restart from fresh states (and, alternating, draw their adversary)."""
    envs = state.training_envs()
    rows = done.nonzero().squeeze(-1)
    if rows.numel():
        envs.states = envs.states.clone()
        fresh, new = fresh_states(envs, game, cfg, state.spaces.device, int(rows.numel()))
        envs.states[rows] = fresh
        envs.t[rows] = 0
        if new is None:
            refresh_cache(envs, game, state.spaces.device, rows)
        else:
            _set_cache(envs, rows, new)
        if phase == "alt_robot":
            draw_adversaries(state, cfg, rows)


@torch.no_grad()
def collect(state: TrainState, game: ReachAvoidGame, cfg: SolverConfig, phase: str | None) -> None:
    """One batched env step: act, store n_envs transitions, reset finished envs in place."""
    envs, sp, split = state.training_envs(), state.spaces, state.time_split
    t_act = time.perf_counter()
    a_r, a_a_unit, mean_row = _actions(state, cfg, phase)
    u_r = to_box(a_r, sp.robot_low, sp.robot_high)
    u_a, a_a = adv_to_full(sp, a_a_unit, envs.low, envs.high)
    t_env = time.perf_counter()
    split["act"] += t_env - t_act
    game_t0 = dict(getattr(game, "timers", None) or {})

    rows = _advance(state, game, cfg, u_r, u_a)
    envs.buffer.add({**rows, "a_a": a_a, "mean_row": mean_row})
    _restart_finished(state, game, cfg, rows["done"], phase)
    state.env_steps += cfg.n_envs
    split["env"] += time.perf_counter() - t_env
    for k, v in (getattr(game, "timers", None) or {}).items():  # the game's parts of this env step
        split[f"env.{k}"] = split.get(f"env.{k}", 0.0) + v - game_t0.get(k, 0.0)
