"""Critic targets: the reach-avoid backup, margin shaping and n-step chains along stored episodes.

Conventions (paper Sec. III-IV): margins ``l`` (target: l <= 0) and ``g``
(failure: g > 0) are taken at the state where a transition *starts*; a transition is *terminal*
when that state is in the target or failure set, and its target is ``max(l, g)`` moved
``terminal_margin`` further from zero. Otherwise ``y = (1-γ) max(l, g) + γ max(g, min(l, Q'))``.
These are the one place targets are formed, so every option that changes them acts here.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .buffer import ReplayBuffer
from .config import SolverConfig

__all__ = ["reach_avoid_target", "shape_margin", "backup", "chains", "chain_backup"]


def shape_margin(m: Tensor, scale: float) -> Tensor:
    """φ(m) = sign(m) c log(1 + |m|/c): odd, strictly increasing, slope 1 at zero; c = 0 is the identity."""
    if not scale:
        return m
    return torch.sign(m) * scale * torch.log1p(m.abs() / scale)


def reach_avoid_target(
    l: Tensor,
    g: Tensor,
    q_next: Tensor,
    terminal: Tensor,
    gamma: float,
    terminal_margin: float = 0.0,
    failure_penalty: float = 0.0,
    propagate_failure: bool = False,
) -> Tensor:
    """Discounted reach-avoid critic target (ISAACS "reach-avoid" mode), elementwise.

    ``y = (1-γ) max(l, g) + γ max(g, min(l, q_next))``, and ``y = max(l, g) ± terminal_margin``
    where ``terminal`` (+ in the failure set, g > 0, which wins over a same-step reach; − in the
    target), and a failure's raised by ``failure_penalty`` more. Both move terminal values away
    from zero without changing their sign, so the reach-avoid set {V <= 0} of the undiscounted game
    is unchanged. ``propagate_failure`` drops the min with ``l`` from the continuation.
    """
    stop = torch.maximum(l, g)
    reach_or_go_on = q_next if propagate_failure else torch.minimum(l, q_next)
    cont = (1.0 - gamma) * stop + gamma * torch.maximum(g, reach_or_go_on)
    if terminal_margin or failure_penalty:
        stop = stop + torch.where(g > 0, terminal_margin + failure_penalty, -terminal_margin)
    return torch.where(terminal, stop, cont)


def backup(cfg: SolverConfig, l: Tensor, g: Tensor, q_next: Tensor, terminal: Tensor, gamma: float) -> Tensor:
    """The configured critic target of stored margins (shaped, if asked) and a next-state value."""
    return reach_avoid_target(
        shape_margin(l, cfg.margin_shaping),
        shape_margin(g, cfg.margin_shaping),
        q_next,
        terminal,
        gamma,
        cfg.terminal_margin,
        cfg.failure_penalty,
        cfg.propagate_failure,
    )


def chains(buffer: ReplayBuffer, n_step: int, n_envs: int, idx: Tensor, mean_row: Tensor) -> tuple[Tensor, Tensor]:
    """Each sampled row's chain: the ring rows of its environment's next steps (B, n) and how many
    of them count (B,): all n for a mean-acting row, fewer where its episode ended or the newest
    data stops, 1 for every other row. An environment's rows lie n_envs apart, since each batched
    step writes one row per environment in order."""
    j = torch.arange(n_step, device=idx.device)
    rows = (idx[:, None] + j * n_envs) % buffer.capacity
    written = j * n_envs <= buffer.rows_after(idx)[:, None]
    done = buffer.data["done"][rows].long()
    ended_before = (done.cumsum(1) - done) > 0  # an earlier step of the chain ended its episode
    counts = written & ~ended_before & (mean_row[:, None] | (j == 0))
    return rows, counts.long().cumprod(1).sum(1)


def chain_backup(
    cfg: SolverConfig, buffer: ReplayBuffer, rows: Tensor, length: Tensor, q_boot: Tensor, gamma: float
) -> Tensor:
    """The reach-avoid backup composed from the last counted step of each chain to its first,
    bootstrapped on ``q_boot`` at the last counted step's next state (one-step where length 1)."""
    data = buffer.data
    y = q_boot
    for j in reversed(range(rows.shape[1])):
        r = rows[:, j]
        y_j = backup(cfg, data["l"][r], data["g"][r], y, data["terminal"][r], gamma)
        y = torch.where(j < length, y_j, y)
    return y
