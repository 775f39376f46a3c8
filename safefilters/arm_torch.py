"""Batched torch evaluation of the two-link arm (`safefilters.arm` holds its one definition).

Kept apart so that the arm's parameters, formulas and CasADi evaluation import without torch; this
module is what simulation and training use, and the only arm module that needs torch.
"""

from __future__ import annotations

from types import SimpleNamespace

import torch

from .arm import ArmParams, forward_dynamics, kinematics, kinetic_energy, limit_speed

__all__ = ["TORCH_OPS", "TorchArm"]

Tensor = torch.Tensor
TORCH_OPS = SimpleNamespace(sin=torch.sin, cos=torch.cos, clip=lambda z, lo, hi: torch.clamp(z, min=lo, max=hi))


class TorchArm:
    """Batched torch evaluation of the arm. Joint state x = (q1, q2, q̇1, q̇2), shape (B, 4)."""

    def __init__(self, params: ArmParams):
        self.params = params
        w = params.max_joint_speed
        self.speed_limit = None if w is None else torch.tensor(w, dtype=torch.float64)

    def acceleration(self, x: Tensor, u: Tensor, friction: Tensor | None = None) -> Tensor:
        b = None if friction is None else (friction[..., 0], friction[..., 1])
        qdd = forward_dynamics(self.params, x[:, 1], x[:, 2], x[:, 3], u[:, 0], u[:, 1], TORCH_OPS, b)
        return torch.stack(qdd, dim=-1)

    def derivative(
        self, x: Tensor, u: Tensor, speed_limit: Tensor | None = None, friction: Tensor | None = None
    ) -> Tensor:
        """ẋ = (q̇ within the speed limit, q̈): inside an RK4 step the joints never move faster
        than the drives allow, which keeps coarse substeps accurate when a joint is at its limit."""
        w = self.speed_limit if speed_limit is None else speed_limit
        return torch.cat([limit_speed(x[:, 2:4], w, TORCH_OPS), self.acceleration(x, u, friction)], dim=-1)

    def step(
        self,
        x: Tensor,
        u: Tensor,
        dt: float,
        substeps: int = 1,
        speed_limit: Tensor | None = None,
        friction: Tensor | None = None,
    ) -> Tensor:
        """Advance by dt with `substeps` RK4 steps, torque held constant (zero-order hold), joint
        speeds limited after each. `speed_limit` and `friction` ((2,) or (B, 2)) override the arm's
        drives, so two arms with the same links but different drives can share one integration."""
        w = self.speed_limit if speed_limit is None else speed_limit
        h = dt / substeps
        for _ in range(substeps):
            k1 = self.derivative(x, u, w, friction)
            k2 = self.derivative(x + 0.5 * h * k1, u, w, friction)
            k3 = self.derivative(x + 0.5 * h * k2, u, w, friction)
            k4 = self.derivative(x + h * k3, u, w, friction)
            x = x + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
            if w is not None:
                x = torch.cat([x[:, :2], limit_speed(x[:, 2:4], w, TORCH_OPS)], dim=-1)
        return x

    def points(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """World positions of base, elbow and end effector, each (B, 2)."""
        ex, ey, px, py = kinematics(self.params, x[:, 0], x[:, 1], TORCH_OPS)
        base = torch.tensor(self.params.base, dtype=x.dtype).expand(x.shape[0], 2)
        return base, torch.stack([ex, ey], -1), torch.stack([px, py], -1)

    def point_velocities(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """World velocities of the elbow and end effector, each (B, 2)."""
        (l1, l2), th = self.params.link_lengths, self.params.base_angle
        q1, q2, qd1, qd2 = x.unbind(-1)
        t1, t12 = q1 + th, q1 + q2 + th
        ve = torch.stack([-l1 * torch.sin(t1) * qd1, l1 * torch.cos(t1) * qd1], -1)
        w12 = qd1 + qd2
        vp = ve + torch.stack([-l2 * torch.sin(t12) * w12, l2 * torch.cos(t12) * w12], -1)
        return ve, vp

    def energy(self, x: Tensor) -> Tensor:
        return kinetic_energy(self.params, x[:, 1], x[:, 2], x[:, 3], TORCH_OPS)

    def observation(self, x: Tensor) -> Tensor:
        """The arm's 12-number observation: cos/sin q, q̇, elbow, end effector, end-effector velocity."""
        _, elbow, ee = self.points(x)
        _, v_ee = self.point_velocities(x)
        q = x[:, :2]
        return torch.cat(
            [
                torch.cos(q[:, :1]),
                torch.sin(q[:, :1]),
                torch.cos(q[:, 1:2]),
                torch.sin(q[:, 1:2]),
                x[:, 2:4],
                elbow,
                ee,
                v_ee,
            ],
            dim=-1,
        )
