"""Robot reachers other than NoSafety: a resolved-rate straight-line reacher, batched in torch.

The simulated human and the data must read and contain robots that move as the learned policies do
(fast, straight at an object), not only NoSafety's gentle computed-torque approach. The reacher
commands the end effector along the straight line to its target at a cruise speed, slowing inside
`slow_radius`: desired EE velocity v* = speed · (o − p)/|o − p| · min(1, |o − p| / slow_radius),
joint velocity q̇* = J⁺ v* (damped least squares), and torque u = M(q) k (q̇* − q̇) + C q̇ + b q̇,
clipped to the box. A different law from NoSafety's (velocity, not position, tracking), so a test
of "reads any robot" cannot pass by matching NoSafety's torques.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from safefilters.arm import ArmParams, ee_jacobian, inverse_dynamics, kinematics
from safefilters.arm_torch import TORCH_OPS

from .scene import Scene, check_state

Tensor = torch.Tensor


@dataclass(frozen=True)
class StraightLineConfig:
    """The straight-line reacher's motion."""

    speed: float = 0.6  # m/s: cruise speed of the end effector (the learned policies' median is ~0.56)
    slow_radius: float = 0.1  # m: inside it the commanded speed falls linearly to zero at the target
    gain: float = 12.0  # 1/s: joint-velocity tracking gain
    damping: float = 0.05  # m: damped-least-squares λ of the Jacobian inverse

    def __post_init__(self):
        for name in ("speed", "slow_radius", "gain", "damping"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"StraightLineConfig.{name} must be a finite number > 0, got {v}")


def straight_line_torque(p: ArmParams, cfg: StraightLineConfig, x: Tensor, target: Tensor) -> Tensor:
    """x (B, 4) arm state, target (B, 2) -> torques (B, 2) in the arm's box (see module doc)."""
    q1, q2, qd1, qd2 = x.unbind(-1)
    _, _, px, py = kinematics(p, q1, q2, TORCH_OPS)
    dx, dy = target[:, 0] - px, target[:, 1] - py
    dist = torch.sqrt(dx * dx + dy * dy).clamp_min(1e-9)
    scale = cfg.speed * torch.clamp(dist / cfg.slow_radius, max=1.0) / dist
    vx, vy = scale * dx, scale * dy
    j11, j12, j21, j22 = ee_jacobian(p, q1, q2, TORCH_OPS)
    lam2 = cfg.damping**2  # q̇* = Jᵀ (J Jᵀ + λ² I)⁻¹ v*
    s11, s12, s22 = j11 * j11 + j12 * j12 + lam2, j11 * j21 + j12 * j22, j21 * j21 + j22 * j22 + lam2
    det = s11 * s22 - s12 * s12
    wx, wy = (s22 * vx - s12 * vy) / det, (s11 * vy - s12 * vx) / det
    w1, w2 = j11 * wx + j21 * wy, j12 * wx + j22 * wy
    u = inverse_dynamics(p, q2, qd1, qd2, cfg.gain * (w1 - qd1), cfg.gain * (w2 - qd2), TORCH_OPS)
    high = torch.as_tensor(p.torque_high, dtype=x.dtype)
    return torch.stack(u, -1).clamp(-high, high)


class StraightLineReacher:
    """A robot controller: numpy state batch (B, 8) -> torques (B, 2), straight at the object closest
    to its end effector at the first call after `reset` (it commits to that object)."""

    def __init__(self, scene: Scene, config: StraightLineConfig = StraightLineConfig()):
        self.scene, self.config = scene, config
        self.goal: Tensor | None = None

    def reset(self, batch: int) -> None:
        self.goal = None

    def __call__(self, state) -> np.ndarray:
        x = check_state(state)
        if self.goal is None or self.goal.shape[0] != x.shape[0]:
            _, _, ee = self.scene.robot.points(x[:, :4])
            self.goal = self.scene.object_distances(ee).argmin(dim=1)
        return straight_line_torque(
            self.scene.config.robot, self.config, x[:, :4], self.scene.objects[self.goal]
        ).numpy()
