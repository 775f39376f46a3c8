"""Task-space computed-torque control of the two-link arm toward an end-effector target.

The law: a PD acceleration on the end effector, `a = Kp (p* − p) − Kd ṗ`, mapped to joint
accelerations with a damped inverse of the Jacobian, `q̈ = J⁺ (a − J̇ q̇)`, then to torques with the
arm's inverse dynamics `u = M q̈ + C q̇`, clipped to the box. Task space (not joint space) gives
near-straight end-effector paths, so a goal's direction is legible to an observer and the elbow
never flips branch. It is written once over a backend (see `arm.py`): `CasadiComputedTorque`
evaluates it through one CasADi Function mapped over the batch (no Python call per item),
`torch_computed_torque` with torch for simulated humans and batched plans (torch imported only there).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from .arm import CASADI_OPS, ArmParams, ee_jacobian, ee_jacobian_dot_qd, inverse_dynamics, kinematics
from .casadi_map import MappedFunction

if TYPE_CHECKING:
    import torch

__all__ = ["PDGains", "computed_torque_law", "torch_computed_torque", "CasadiComputedTorque"]


@dataclass(frozen=True)
class PDGains:
    """End-effector PD gains (critically damped when kd = 2 sqrt(kp)) and Jacobian damping."""

    kp: float = 4.0
    kd: float = 4.0
    damping: float = 0.05  # m: damped-least-squares λ, keeps the law bounded near singularities
    joint_damping: float = 2.0  # 1/s: damps joint motion the end-effector PD cannot see (near singular)


def computed_torque_law(
    p: ArmParams, g: PDGains, q1, q2, qd1, qd2, target: tuple[Any, Any], ops: Any
) -> tuple[Any, Any]:
    """Unclipped torques driving the end effector toward the target (tx, ty)."""
    tx, ty = target
    _, _, px, py = kinematics(p, q1, q2, ops)
    j11, j12, j21, j22 = ee_jacobian(p, q1, q2, ops)
    vx, vy = j11 * qd1 + j12 * qd2, j21 * qd1 + j22 * qd2
    bx, by = ee_jacobian_dot_qd(p, q1, q2, qd1, qd2, ops)
    ax = g.kp * (tx - px) - g.kd * vx - bx
    ay = g.kp * (ty - py) - g.kd * vy - by
    # damped least squares: q̈ = Jᵀ (J Jᵀ + λ² I)⁻¹ a
    lam2 = g.damping**2
    s11, s12, s22 = j11 * j11 + j12 * j12 + lam2, j11 * j21 + j12 * j22, j21 * j21 + j22 * j22 + lam2
    det = s11 * s22 - s12 * s12
    wx, wy = (s22 * ax - s12 * ay) / det, (s11 * ay - s12 * ax) / det
    a1 = j11 * wx + j21 * wy - g.joint_damping * qd1
    a2 = j12 * wx + j22 * wy - g.joint_damping * qd2
    return inverse_dynamics(p, q2, qd1, qd2, a1, a2, ops)


def torch_computed_torque(p: ArmParams, g: PDGains, x: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Batched torch evaluation: x (B, 4), target (B, 2) -> torques (B, 2) clipped to the box
    (torch is imported here, so that the CasADi law imports without it)."""
    import torch

    from .arm_torch import TORCH_OPS

    u = computed_torque_law(p, g, x[:, 0], x[:, 1], x[:, 2], x[:, 3], (target[:, 0], target[:, 1]), TORCH_OPS)
    high = torch.as_tensor(p.torque_high, dtype=x.dtype)
    return torch.stack(u, -1).clamp(-high, high)


class CasadiComputedTorque:
    """The computed-torque law as a CasADi Function, evaluated for a whole batch in one call."""

    def __init__(self, params: ArmParams, gains: PDGains = PDGains()):
        self.params, self.gains = params, gains
        x, r = ca.SX.sym("x", 4), ca.SX.sym("target", 2)
        u1, u2 = computed_torque_law(params, gains, x[0], x[1], x[2], x[3], (r[0], r[1]), CASADI_OPS)
        hi = params.torque_high
        u = ca.vertcat(ca.fmin(ca.fmax(u1, -hi[0]), hi[0]), ca.fmin(ca.fmax(u2, -hi[1]), hi[1]))
        self.function = ca.Function("computed_torque", [x, r], [u])
        self._mapped = MappedFunction(self.function)

    def __call__(self, x: np.ndarray, target: np.ndarray) -> np.ndarray:
        """x (B, 4), end-effector target (B, 2) -> torques (B, 2)."""
        return self._mapped(x, target)[:, :, 0]
