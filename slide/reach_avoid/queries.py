"""What a trained policy answers: the players' actions and the critic's values, with checked inputs.

`PolicyQueries` is the part of `ReachAvoidSolver` that deployment calls (slide.deploy, the
comparisons): it needs only the networks, the action boxes and the dimensions, so a policy export
(without training state) answers every query. Inputs are validated with one-line errors.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from .networks import SquashedGaussianActor, from_box, to_box

__all__ = ["PolicyQueries", "check_tensor"]


def check_tensor(name: str, t: Any, shape: tuple[int | None, ...]) -> Tensor:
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


class PolicyQueries:
    """Queries of a solver's robot, adversary and critic (mixed into ReachAvoidSolver, which sets
    robot, adversary, critic, device, the dimensions and the boxes)."""

    robot: SquashedGaussianActor
    adversary: SquashedGaussianActor
    critic: torch.nn.Module  # (obs, u_R, u_A) -> (Q1, Q2), in the actions' unit boxes
    device: torch.device
    obs_dim: int
    robot_dim: int
    adv_dim: int
    robot_low: Tensor
    robot_high: Tensor
    adv_low: Tensor
    adv_high: Tensor

    def _check_obs(self, obs: Tensor) -> Tensor:
        return check_tensor("obs", obs, (None, self.obs_dim)).to(self.device, torch.float32)

    def _check_adv_box(self, obs: Tensor, low: Tensor | None, high: Tensor | None) -> tuple[Tensor, Tensor]:
        n = obs.shape[0]
        if low is None and high is None:
            return self.adv_low.expand(n, -1), self.adv_high.expand(n, -1)
        if low is None or high is None:
            raise ValueError("pass both low and high, or neither")
        low = check_tensor("low", low, (n, self.adv_dim)).to(self.device, torch.float32)
        high = check_tensor("high", high, (n, self.adv_dim)).to(self.device, torch.float32)
        if (low > high).any():
            raise ValueError("low must be <= high elementwise")
        return low, high

    @torch.no_grad()
    def robot_policy(self, obs: Tensor, deterministic: bool = True, generator: torch.Generator | None = None) -> Tensor:
        """Robot action (n, robot_action_dim) in its physical box."""
        obs = self._check_obs(obs)
        a = self.robot.deterministic(obs) if deterministic else self.robot.sample(obs, generator)[0]
        return to_box(a, self.robot_low, self.robot_high)

    @torch.no_grad()
    def adversary_policy(
        self,
        obs: Tensor,
        low: Tensor,
        high: Tensor,
        deterministic: bool = True,
        generator: torch.Generator | None = None,
    ) -> Tensor:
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
        u_r = check_tensor("u_robot", u_robot, (n, self.robot_dim)).to(self.device, torch.float32)
        u_a = check_tensor("u_adv", u_adv, (n, self.adv_dim)).to(self.device, torch.float32)
        q1, q2 = self.critic(
            obs, from_box(u_r, self.robot_low, self.robot_high), from_box(u_a, self.adv_low, self.adv_high)
        )
        return torch.maximum(q1, q2)

    @torch.no_grad()
    def state_value(self, obs: Tensor, low: Tensor | None = None, high: Tensor | None = None) -> Tensor:
        """V(obs) (n,): Q at the deterministic robot and adversary actions (box: given or full)."""
        obs = self._check_obs(obs)
        low, high = self._check_adv_box(obs, low, high)
        u_r = to_box(self.robot.deterministic(obs), self.robot_low, self.robot_high)
        u_a = to_box(self.adversary.deterministic(obs), low, high)
        return self.value(obs, u_r, u_a)
