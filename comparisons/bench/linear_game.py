"""A micro-benchmark of the solver's update and collection speed on a synthetic linear game.

`slide bench` (comparisons.bench.update) times the solver's gradient steps on it without the scene's
cost; `measure` also times batched environment steps.
"""

from __future__ import annotations

import time

import torch

from slide.reach_avoid.config import SolverConfig

__all__ = ["LinearGame", "setup", "measure"]


class LinearGame:
    """A synthetic stable linear game: x' = x A + u_R B + u_A D, target |x_0| <= 0.05, failure |x_1| > 3."""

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


def setup(
    obs_dim: int = 24,
    robot_dim: int = 2,
    adv_dim: int = 2,
    hidden: int = 256,
    depth: int = 4,
    batch_size: int = 256,
    n_envs: int = 256,
    device: str = "cpu",
) -> tuple[SolverConfig, LinearGame]:
    """The benchmark's solver config (updates from the first step, one actor step per update) and game."""
    cfg = SolverConfig(
        hidden=hidden,
        depth=depth,
        batch_size=batch_size,
        n_envs=n_envs,
        buffer_size=max(batch_size, n_envs) * 64,
        learning_starts=0,
        actor_every=1,
        pretrain_robot_steps=0,
        pretrain_adversary_steps=0,
        alternate_steps=10**9,
        adversary_block=10**9,
        robot_block=1,
        device=device,
    )
    return cfg, LinearGame(obs_dim, robot_dim, adv_dim)


def measure(s, n_updates: int = 200, n_collect: int = 50) -> dict:
    """Time `n_updates` gradient steps and `n_collect` batched env steps of the solver `s` (built from
    `setup`) after filling a quarter of its buffer."""
    cfg = s.cfg
    s._init_training()
    for _ in range(max(2, cfg.buffer_size // (4 * cfg.n_envs))):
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
    env = n_collect * cfg.n_envs / (time.perf_counter() - t)
    return {
        "grad_steps_per_s": upd,
        "env_steps_per_s": env,
        "obs_dim": s.obs_dim,
        "hidden": cfg.hidden,
        "depth": cfg.depth,
        "batch_size": cfg.batch_size,
        "n_envs": cfg.n_envs,
        "threads": torch.get_num_threads(),
        "device": cfg.device,
    }
