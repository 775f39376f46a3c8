"""The reference reach-avoid SAC update: the solver's gradient step as the textbook writes it (the fast update
is checked against it).

`fast_update` (slide/reach_avoid/update.py) computes the same losses and gradients faster; tests compare the two on
random batches (same seeds, float tolerance), and `slide bench` times both. `ReferenceSolver` is
the solver with the reference layout throughout: a `TwinCritic` (two `nn.Sequential` MLPs), default
`torch.optim.Adam` and this update, one network at a time, written as a function of the solver.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torch.nn import functional as F

from slide.reach_avoid.config import gamma_at
from slide.reach_avoid.networks import TwinCritic
from slide.reach_avoid.solver import ReachAvoidSolver

__all__ = ["reference_update", "ReferenceSolver"]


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


def reference_update(self: Any, phase: str) -> None:
    """One gradient step as the textbook writes it (each twin its own MLP, default Adam):
    critic always; the phase's actor (and temperature) every actor_every."""
    c = self.cfg
    idx = self.buffer.sample_index(c.batch_size, self.rng)
    b = self.buffer.take(idx)
    y = _critic_target(self, phase, idx, b)
    q1, q2 = self.critic(b["obs"], b["a_r"], b["a_a"])
    critic_loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
    self._step_opt("critic", critic_loss, self._params["critic"])
    ch = self._chunk
    ch["critic_loss"] += float(critic_loss.detach())
    ch["q_mean"] += float(q1.detach().mean())
    ch["n_critic"] += 1
    if self.grad_steps % c.actor_every == 0:
        _actor_step(self, phase, b)
    with torch.no_grad():
        torch._foreach_lerp_(self._params["critic_target"], self._params["critic"], c.tau)
    self.grad_steps += 1


@torch.no_grad()
def _critic_target(self: Any, phase: str, idx: Tensor, b: dict) -> Tensor:
    """The critic's regression target y of the sampled rows `idx` (their batch `b`): the backup from
    the next state, or from the end of each row's chain (mean_rows_n_step > 1)."""
    c = self.cfg
    gamma = gamma_at(c, self.grad_steps)
    chains = self._chains(idx, b["mean_row"]) if c.mean_rows_n_step > 1 else None
    nxt = b  # where the target bootstraps: the next state, or the end of each row's chain
    if chains is not None:
        rows, length = chains
        last = rows.gather(1, (length - 1)[:, None]).squeeze(1)
        nxt = self.buffer.take(last, ("next_obs", "next_low", "next_high"))
    if c.deterministic_robot_target:
        a_r2 = self.robot.deterministic(nxt["next_obs"])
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
        return self._backup(b["l"], b["g"], q_next, b["terminal"], gamma)
    return self._chain_backup(*chains, q_next, gamma)


def _actor_step(self: Any, phase: str, b: dict) -> None:
    """The phase's actor step (robot or adversary, the critic frozen) and its temperature's."""
    c, ch = self.cfg, self._chunk
    target_h = c.target_entropy_per_dim
    if phase in ("robot", "alt_robot"):
        a_r, logp = self.robot.sample(b["obs"], self.rng)
        with _Frozen(self._params["critic"]):
            q1, q2 = self.critic(b["obs"], a_r, b["a_a"])
            loss = (torch.maximum(q1, q2) + self._alpha("robot") * logp).mean()
            self._step_opt("robot", loss, self._params["robot"])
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


class ReferenceSolver(ReachAvoidSolver):
    """`ReachAvoidSolver` with the plain layout and update (the tests' and bench's reference)."""

    critic_class = TwinCritic
    adam_options: dict = {}

    def _update(self, phase: str) -> None:
        reference_update(self, phase)
