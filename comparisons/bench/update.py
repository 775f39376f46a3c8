"""Speed of the gradient step beside its references, measured in one process (`slide bench`).

Three updates of the same networks and batch, timed in interleaved rounds so that the machine's
load falls on all alike (medians over rounds, wall and process CPU time):

* ``textbook``: a plain two-player SAC update written from the textbook (`TextbookSAC`): two
  ``nn.Sequential`` Q networks on ``[obs, a_R, a_A]``, a squashed-Gaussian actor per player, default
  Adam, critic every step, one actor and its temperature every ``actor_every`` steps, Polyak target;
* ``reference``: the solver's plain per-network update (`comparisons.bench.reference.ReferenceSolver`);
* ``fast``: the solver's update (`update.fast_update`).
"""

from __future__ import annotations

import copy
import math
import statistics
import time
from typing import Any

import torch
from torch import Tensor
from torch.nn import functional as F

from comparisons.bench import linear_game as benchmark
from comparisons.bench.reference import ReferenceSolver
from slide.reach_avoid.networks import SquashedGaussianActor, mlp
from slide.reach_avoid.solver import ReachAvoidSolver

__all__ = ["TextbookSAC", "update_rates"]


class TextbookSAC:
    """A textbook two-player SAC update on a replay batch (obs, a_R, a_A, l, g, next_obs)."""

    def __init__(
        self,
        obs_dim: int,
        robot_dim: int,
        adv_dim: int,
        hidden: int,
        depth: int,
        batch_size: int,
        actor_every: int = 2,
        seed: int = 0,
    ) -> None:
        torch.manual_seed(seed)
        d = obs_dim + robot_dim + adv_dim
        self.q1, self.q2 = mlp(d, 1, hidden, depth), mlp(d, 1, hidden, depth)
        self.q1_t, self.q2_t = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        self.pi = {
            "robot": SquashedGaussianActor(obs_dim, robot_dim, hidden, depth),
            "adversary": SquashedGaussianActor(obs_dim, adv_dim, hidden, depth),
        }
        self.log_alpha = {k: torch.tensor(math.log(0.05), requires_grad=True) for k in self.pi}
        q_params = [*self.q1.parameters(), *self.q2.parameters()]
        self.opt_q = torch.optim.Adam(q_params, lr=3e-4)
        self.opt_pi = {k: torch.optim.Adam(v.parameters(), lr=3e-4) for k, v in self.pi.items()}
        self.opt_alpha = {k: torch.optim.Adam([v], lr=3e-4) for k, v in self.log_alpha.items()}
        self.actor_every, self.steps, self.batch_size = actor_every, 0, batch_size
        g = torch.Generator().manual_seed(seed)
        n = 16 * batch_size
        self.data = {
            "obs": torch.randn(n, obs_dim, generator=g),
            "next_obs": torch.randn(n, obs_dim, generator=g),
            "a_r": torch.rand(n, robot_dim, generator=g) * 2 - 1,
            "a_a": torch.rand(n, adv_dim, generator=g) * 2 - 1,
            "l": torch.randn(n, generator=g),
            "g": torch.randn(n, generator=g),
        }

    @staticmethod
    def _q(net: torch.nn.Module, obs: Tensor, a_r: Tensor, a_a: Tensor) -> Tensor:
        return net(torch.cat([obs, a_r, a_a], -1)).squeeze(-1)

    def update(self, player: str) -> None:
        idx = torch.randint(self.data["obs"].shape[0], (self.batch_size,))
        b = {k: v[idx] for k, v in self.data.items()}
        with torch.no_grad():
            a_r2, _ = self.pi["robot"].sample(b["next_obs"])
            a_a2, _ = self.pi["adversary"].sample(b["next_obs"])
            q_next = torch.maximum(
                self._q(self.q1_t, b["next_obs"], a_r2, a_a2), self._q(self.q2_t, b["next_obs"], a_r2, a_a2)
            )
            y = 0.01 * torch.maximum(b["l"], b["g"]) + 0.99 * torch.maximum(b["g"], torch.minimum(b["l"], q_next))
        loss = F.mse_loss(self._q(self.q1, b["obs"], b["a_r"], b["a_a"]), y) + F.mse_loss(
            self._q(self.q2, b["obs"], b["a_r"], b["a_a"]), y
        )
        self.opt_q.zero_grad()
        loss.backward()
        self.opt_q.step()
        if self.steps % self.actor_every == 0:
            a, logp = self.pi[player].sample(b["obs"])
            a_r, a_a = (a, b["a_a"]) if player == "robot" else (b["a_r"], a)
            q1, q2 = self._q(self.q1, b["obs"], a_r, a_a), self._q(self.q2, b["obs"], a_r, a_a)
            q = torch.maximum(q1, q2) if player == "robot" else -torch.minimum(q1, q2)
            loss = (q + self.log_alpha[player].detach().exp() * logp).mean()
            self.opt_pi[player].zero_grad()
            loss.backward()  # the critic's own gradients from this are cleared at its next step
            self.opt_pi[player].step()
            loss_a = -(self.log_alpha[player] * (logp.detach() - 2.0)).mean()
            self.opt_alpha[player].zero_grad()
            loss_a.backward()
            self.opt_alpha[player].step()
        with torch.no_grad():
            for net, tgt in ((self.q1, self.q1_t), (self.q2, self.q2_t)):
                for p, pt in zip(net.parameters(), tgt.parameters()):
                    pt.lerp_(p, 0.005)
        self.steps += 1


def update_rates(
    obs_dim: int = 24,
    action_dims: tuple[int, int] = (2, 2),
    hidden: int = 256,
    depth: int = 3,
    batch_size: int = 256,
    rounds: int = 7,
    steps_per_round: int = 20,
    threads: tuple[int, ...] = (1,),
) -> dict:
    """Gradient steps/s of the textbook, reference and fast updates (medians over interleaved
    rounds, wall clock and this process's CPU time), each fast thread count in `threads` beside
    the one-thread references; alternating robot and adversary actor steps. `action_dims`: the robot's
    and the adversary's action dimensions."""
    robot_dim, adv_dim = action_dims
    cfg, game = benchmark.setup(obs_dim, robot_dim, adv_dim, hidden, depth, batch_size, 128)
    runs: dict[str, Any] = {
        "textbook": TextbookSAC(obs_dim, robot_dim, adv_dim, hidden, depth, batch_size, cfg.actor_every)
    }
    for name, cls in (("reference", ReferenceSolver), ("fast", ReachAvoidSolver)):
        s = cls(game, cfg)
        s._init_training()
        for _ in range(8):
            s._collect(None)
        runs[name] = s

    def step(name: str, i: int) -> None:
        if name == "textbook":
            runs[name].update("adversary" if i % 2 else "robot")
        else:
            runs[name]._update("alt_adversary" if i % 2 else "alt_robot")

    variants = [(name, 1) for name in ("textbook", "reference")] + [("fast", t) for t in threads]
    old_threads = torch.get_num_threads()
    wall: dict = {v: [] for v in variants}
    cpu: dict = {v: [] for v in variants}
    try:
        for r in range(rounds + 1):  # round 0 warms up
            for name, t in variants:
                torch.set_num_threads(t)
                w0, c0 = time.perf_counter(), time.process_time()
                for i in range(steps_per_round):
                    step(name, i)
                if r:
                    wall[(name, t)].append(steps_per_round / (time.perf_counter() - w0))
                    cpu[(name, t)].append(steps_per_round / (time.process_time() - c0))
    finally:
        torch.set_num_threads(old_threads)
    out: dict[str, Any] = {"obs_dim": obs_dim, "hidden": hidden, "depth": depth, "batch_size": batch_size, "rates": {}}
    for name, t in variants:
        out["rates"][f"{name}@{t}"] = {
            "wall": statistics.median(wall[(name, t)]),
            "cpu": statistics.median(cpu[(name, t)]),
        }
    return out
