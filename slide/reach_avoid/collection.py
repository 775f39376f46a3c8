"""Data collection: the batch of training environments, stepped together, and what they store.

Each batched step the robot and the adversary act (both uniform in the warm-up; the robot's actor
against a uniform adversary in phase 1, against the current adversary or a leaderboard member in
the alternating phase), the game steps, every environment stores one transition (margins at the
state where it starts, see targets.py), and finished environments restart from fresh states. The
solver keeps each environment's observation, margins and adversary box cached between steps.
These functions take the solver whose networks, random generators and buffer they use.
"""

from __future__ import annotations

import time
from typing import Any

import torch
from torch import Tensor

from .buffer import ReplayBuffer
from .leaderboard import draw_adversaries
from .networks import from_box, to_box

__all__ = ["init_training", "collect", "fresh_states", "refresh_cache", "cache_rows", "adv_to_full", "uniform"]


def init_training(solver: Any) -> None:
    if solver.game is None:
        raise ValueError("this solver was loaded without a game; pass game= to load() to train")
    c, dev = solver.cfg, solver.device
    # actions, batches and leaderboard draws (on the solver's device); env resets (CPU, the game's)
    solver.rng = torch.Generator(device=dev).manual_seed(c.seed + 1)
    solver.env_rng = torch.Generator().manual_seed(c.seed + 2)
    o, r, a = solver.obs_dim, solver.robot_dim, solver.adv_dim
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
    solver.buffer = ReplayBuffer(c.buffer_size, spec, device=c.device)
    solver.env_state = solver.game.reset(c.n_envs, solver.env_rng).to(dev)
    solver._pool = None  # game states, then their observation, margins and box
    solver.env_t = torch.zeros(c.n_envs, dtype=torch.long, device=dev)
    solver.env_adv = torch.full((c.n_envs,), -1, dtype=torch.long, device=dev)
    solver._chunk = solver._new_chunk()
    solver._last_eval = {}
    refresh_cache(solver)
    solver._train_ready = True


def cache_rows(solver: Any, s: Tensor) -> list[Tensor]:
    """Observation, margins and adversary box of game states s, as the solver caches them."""
    new = [
        solver.game.observe(s),
        solver.game.target_margin(s),
        solver.game.failure_margin(s),
        *solver.game.adversary_box(s),
    ]
    return [t.to(solver.device, torch.float32).clone() for t in new]


def refresh_cache(solver: Any, rows: Tensor | None = None, new: list[Tensor] | None = None) -> None:
    """Cache the observation, margins and adversary box of the current env states (all rows or
    some; `new`: those rows' values, already computed)."""
    if new is None:
        new = cache_rows(solver, solver.env_state if rows is None else solver.env_state[rows])
    if rows is None:
        solver._obs, solver._l, solver._g, solver._low, solver._high = new
    else:
        for buf, t in zip((solver._obs, solver._l, solver._g, solver._low, solver._high), new):
            buf[rows] = t


def fresh_states(solver: Any, k: int) -> tuple[Tensor, list[Tensor] | None]:
    """k fresh game states for finished environments, with their cache rows when they come from
    the pool (SolverConfig.reset_pool: game.reset's rows in order, refilled a pool at a time)."""
    c = solver.cfg
    if c.reset_pool == 0:
        return solver.game.reset(k, solver.env_rng).to(solver.device), None
    while solver._pool is None or solver._pool[0].shape[0] < k:
        s = solver.game.reset(c.reset_pool, solver.env_rng).to(solver.device)
        new = [s, *cache_rows(solver, s)]
        solver._pool = new if solver._pool is None else [torch.cat(pair) for pair in zip(solver._pool, new)]
    taken = [t[:k] for t in solver._pool]
    solver._pool = [t[k:] for t in solver._pool]
    return taken[0], taken[1:]


def adv_to_full(solver: Any, a_unit: Tensor, low: Tensor, high: Tensor) -> tuple[Tensor, Tensor]:
    """Squashed adversary output -> (physical action in its per-state box, critic-normalised)."""
    u = to_box(a_unit, low, high)
    return u, from_box(u, solver.adv_low, solver.adv_high)


def uniform(solver: Any, n: int, d: int) -> Tensor:
    return 2.0 * torch.rand(n, d, generator=solver.rng, device=solver.device) - 1.0


@torch.no_grad()
def collect(solver: Any, phase: str | None) -> None:
    """One batched env step: act, store n_envs transitions, reset finished envs in place."""
    c, game = solver.cfg, solver.game
    n = c.n_envs
    t_act = time.perf_counter()
    obs, low, high = solver._obs, solver._low, solver._high
    mean_row = torch.zeros(n, dtype=torch.bool, device=solver.device)
    if phase is None:  # warm-up: both players uniform
        a_r = uniform(solver, n, solver.robot_dim)
    else:
        a_r = solver.robot.act(obs, solver.rng)
        k = round(c.mean_action_share * n)
        if k:  # these environments play the deployed policy
            a_r[n - k :] = solver.robot.deterministic(obs[n - k :])
            mean_row[n - k :] = True
    if phase is None or phase == "robot":
        a_a_unit = uniform(solver, n, solver.adv_dim)
    elif phase == "alt_robot":
        a_a_unit = torch.empty(n, solver.adv_dim, device=solver.device)
        for k in torch.unique(solver.env_adv).tolist():  # sorted: deterministic RNG order
            m = solver.env_adv == k
            actor = solver.adversary if k < 0 else solver._lb_modules[k]
            a_a_unit[m] = actor.act(obs[m], solver.rng)
    else:
        a_a_unit = solver.adversary.act(obs, solver.rng)
    u_r = to_box(a_r, solver.robot_low, solver.robot_high)
    u_a, a_a = adv_to_full(solver, a_a_unit, low, high)
    t_env = time.perf_counter()
    solver.time_split["act"] += t_env - t_act
    game_t0 = dict(getattr(game, "timers", None) or {})

    next_state = game.step(solver.env_state, u_r, u_a)
    next_obs = game.observe(next_state).to(solver.device, torch.float32).clone()
    next_low, next_high = [t.to(solver.device, torch.float32).clone() for t in game.adversary_box(next_state)]
    terminal = (solver._l <= 0) | (solver._g > 0)
    solver.env_t += 1
    done = terminal | (solver.env_t >= game.max_steps)
    solver.buffer.add(
        {
            "obs": obs,
            "a_r": from_box(u_r, solver.robot_low, solver.robot_high),
            "a_a": a_a,
            "l": solver._l,
            "g": solver._g,
            "terminal": terminal,
            "next_obs": next_obs,
            "low": low,
            "high": high,
            "next_low": next_low,
            "next_high": next_high,
            "done": done,
            "mean_row": mean_row,
        }
    )
    ch = solver._chunk
    ch["episodes"] += int(done.sum())
    ch["failures"] += int((solver._g > 0).sum())
    ch["successes"] += int(((solver._l <= 0) & (solver._g <= 0)).sum())
    ch["timeouts"] += int((done & ~terminal).sum())

    solver.env_state = next_state
    solver._obs, solver._low, solver._high = next_obs, next_low, next_high
    solver._l = game.target_margin(next_state).to(solver.device, torch.float32).clone()
    solver._g = game.failure_margin(next_state).to(solver.device, torch.float32).clone()
    rows = done.nonzero().squeeze(-1)
    if rows.numel():
        solver.env_state = solver.env_state.clone()
        fresh, cache_rows = fresh_states(solver, int(rows.numel()))
        solver.env_state[rows] = fresh
        solver.env_t[rows] = 0
        refresh_cache(solver, rows, cache_rows)
        if phase == "alt_robot":
            draw_adversaries(solver, rows)
    solver.env_steps += n
    solver.time_split["env"] += time.perf_counter() - t_env
    for k, v in (getattr(game, "timers", None) or {}).items():  # the game's parts of this env step
        solver.time_split[f"env.{k}"] = solver.time_split.get(f"env.{k}", 0.0) + v - game_t0.get(k, 0.0)
