"""The two-link planar arm without gravity: `M(q) q̈ + C(q, q̇) q̇ = B u`, |q̇_i| <= ω_i.

One definition of the arm, written once over a math backend (`sin`, `cos` and elementwise
arithmetic), and evaluated both symbolically with CasADi (controllers, Jacobians) and batched with
torch (simulation, training). Angles are in the arm's base frame; positions in the world frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np
import torch

Tensor = torch.Tensor


@dataclass(frozen=True)
class ArmParams:
    """Geometry, inertia and actuator box of one arm. Links are uniform rods (capsules)."""

    base: tuple[float, float] = (0.0, 0.0)
    base_angle: float = 0.0
    link_lengths: tuple[float, float] = (0.35, 0.35)
    link_masses: tuple[float, float] = (5.0, 5.0)
    link_radius: float = 0.04
    torque_limit: tuple[float, float] = (20.0, 20.0)
    # rad/s per joint (None = unlimited): the drives hold each joint's speed within ±ω, as the
    # safety-rated speed limit of a collaborative robot does: positions advance at the limited
    # speed inside each RK4 stage and speeds are clipped after every substep (a torque-speed curve
    # with this limit made the ODE too stiff for RK4 at 8 substeps).
    max_joint_speed: tuple[float, float] | None = None
    # N·m·s/rad per joint: viscous drive friction, τ_f = −b q̇ (0 = frictionless rigid body). With it
    # a held torque τ settles near speed τ/b, so a torque box bounds speed, not only acceleration.
    # RK4 stays stable while h·b·λ_max(M⁻¹) < 2.78 (h the substep): keep b modest on light links.
    joint_friction: tuple[float, float] = (0.0, 0.0)

    @property
    def torque_low(self) -> np.ndarray:
        return -np.asarray(self.torque_limit, dtype=float)

    @property
    def torque_high(self) -> np.ndarray:
        return np.asarray(self.torque_limit, dtype=float)

    @property
    def reach(self) -> float:
        return float(sum(self.link_lengths))

    def inertia_terms(self) -> tuple[float, float, float]:
        """Constants (a, b, d) with M = [[a + 2b cos q2, d + b cos q2], [d + b cos q2, d]]."""
        (l1, l2), (m1, m2) = self.link_lengths, self.link_masses
        lc1, lc2 = l1 / 2, l2 / 2
        i1, i2 = m1 * l1**2 / 12, m2 * l2**2 / 12
        a = m1 * lc1**2 + i1 + m2 * (l1**2 + lc2**2) + i2
        b = m2 * l1 * lc2
        d = m2 * lc2**2 + i2
        return a, b, d


# --- backend-generic formulas (the one definition) ---------------------------------------------

TORCH_OPS = SimpleNamespace(sin=torch.sin, cos=torch.cos, clip=lambda z, lo, hi: torch.clamp(z, min=lo, max=hi))
CASADI_OPS = SimpleNamespace(sin=ca.sin, cos=ca.cos, clip=lambda z, lo, hi: ca.fmin(ca.fmax(z, lo), hi))


def limit_speed(qd: Any, w: Any, ops: Any) -> Any:
    """Joint speeds q̇ held within ±ω (elementwise; ω = None leaves them alone)."""
    return qd if w is None else ops.clip(qd, -w, w)


def mass_matrix_entries(p: ArmParams, q2: Any, ops: Any) -> tuple[Any, Any, Any]:
    """(M11, M12, M22) of the symmetric inertia matrix."""
    a, b, d = p.inertia_terms()
    c2 = ops.cos(q2)
    return a + 2 * b * c2, d + b * c2, d + 0 * c2


def coriolis_terms(p: ArmParams, q2: Any, qd1: Any, qd2: Any, ops: Any) -> tuple[Any, Any]:
    """The Coriolis/centrifugal vector C(q, q̇) q̇."""
    _, b, _ = p.inertia_terms()
    h = -b * ops.sin(q2)
    return h * qd2 * (2 * qd1 + qd2), -h * qd1 * qd1


def forward_dynamics(
    p: ArmParams, q1, q2, qd1, qd2, u1, u2, ops: Any, friction: tuple[Any, Any] | None = None
) -> tuple[Any, Any]:
    """Joint accelerations q̈ = M⁻¹ (u − C q̇ − b q̇), with B = I (b: viscous friction, often 0;
    `friction` overrides the arm's b, e.g. per batch row when two arms share one integration)."""
    m11, m12, m22 = mass_matrix_entries(p, q2, ops)
    c1, c2 = coriolis_terms(p, q2, qd1, qd2, ops)
    b1, b2 = p.joint_friction if friction is None else friction
    r1, r2 = u1 - c1 - b1 * qd1, u2 - c2 - b2 * qd2
    det = m11 * m22 - m12 * m12
    return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


def inverse_dynamics(p: ArmParams, q2, qd1, qd2, a1, a2, ops: Any) -> tuple[Any, Any]:
    """Torques u = M(q) a + C(q, q̇) q̇ + b q̇ that produce joint accelerations a."""
    m11, m12, m22 = mass_matrix_entries(p, q2, ops)
    c1, c2 = coriolis_terms(p, q2, qd1, qd2, ops)
    b1, b2 = p.joint_friction
    return m11 * a1 + m12 * a2 + c1 + b1 * qd1, m12 * a1 + m22 * a2 + c2 + b2 * qd2


def kinematics(p: ArmParams, q1, q2, ops: Any) -> tuple[Any, Any, Any, Any]:
    """World positions (elbow_x, elbow_y, ee_x, ee_y)."""
    l1, l2 = p.link_lengths
    t1, t12 = q1 + p.base_angle, q1 + q2 + p.base_angle
    ex = p.base[0] + l1 * ops.cos(t1)
    ey = p.base[1] + l1 * ops.sin(t1)
    return ex, ey, ex + l2 * ops.cos(t12), ey + l2 * ops.sin(t12)


def ee_jacobian(p: ArmParams, q1, q2, ops: Any) -> tuple[Any, Any, Any, Any]:
    """Entries (J11, J12, J21, J22) of the end-effector Jacobian d(ee)/dq."""
    l1, l2 = p.link_lengths
    t1, t12 = q1 + p.base_angle, q1 + q2 + p.base_angle
    s1, c1, s12, c12 = ops.sin(t1), ops.cos(t1), ops.sin(t12), ops.cos(t12)
    return -l1 * s1 - l2 * s12, -l2 * s12, l1 * c1 + l2 * c12, l2 * c12


def ee_jacobian_dot_qd(p: ArmParams, q1, q2, qd1, qd2, ops: Any) -> tuple[Any, Any]:
    """The velocity-product acceleration J̇(q, q̇) q̇ of the end effector."""
    l1, l2 = p.link_lengths
    t1, t12 = q1 + p.base_angle, q1 + q2 + p.base_angle
    w1, w12 = qd1 * qd1, (qd1 + qd2) * (qd1 + qd2)
    return (-l1 * ops.cos(t1) * w1 - l2 * ops.cos(t12) * w12, -l1 * ops.sin(t1) * w1 - l2 * ops.sin(t12) * w12)


def kinetic_energy(p: ArmParams, q2, qd1, qd2, ops: Any):
    """½ q̇ᵀ M q̇ (no gravity, so this is the total energy)."""
    m11, m12, m22 = mass_matrix_entries(p, q2, ops)
    return 0.5 * (m11 * qd1 * qd1 + 2 * m12 * qd1 * qd2 + m22 * qd2 * qd2)


# --- batched torch evaluation ------------------------------------------------------------------


class TorchArm:
    """Batched torch evaluation of the arm. Joint state x = (q1, q2, q̇1, q̇2), shape (B, 4)."""

    def __init__(self, params: ArmParams):
        self.params = params
        w = params.max_joint_speed
        self.speed_limit = None if w is None else torch.tensor(w, dtype=torch.float64)

    def acceleration(self, x: Tensor, u: Tensor, friction: Tensor | None = None) -> Tensor:
        b = None if friction is None else (friction[..., 0], friction[..., 1])
        qdd = forward_dynamics(self.params, x[:, 0], x[:, 1], x[:, 2], x[:, 3], u[:, 0], u[:, 1], TORCH_OPS, b)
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


# --- symbolic CasADi evaluation ----------------------------------------------------------------


@dataclass
class CasadiArm:
    """Symbolic CasADi functions of the arm, built once: dynamics, kinematics and Jacobians."""

    params: ArmParams
    x: ca.SX = field(init=False, repr=False)
    u: ca.SX = field(init=False, repr=False)

    def __post_init__(self):
        self.x = ca.SX.sym("x", 4)
        self.u = ca.SX.sym("u", 2)
        q1, q2, qd1, qd2 = (self.x[i] for i in range(4))
        qdd = forward_dynamics(self.params, q1, q2, qd1, qd2, self.u[0], self.u[1], CASADI_OPS)
        w = self.params.max_joint_speed or (None, None)
        self.xdot = ca.vertcat(limit_speed(qd1, w[0], CASADI_OPS), limit_speed(qd2, w[1], CASADI_OPS), *qdd)
        ex, ey, px, py = kinematics(self.params, q1, q2, CASADI_OPS)
        self.elbow_expr, self.ee_expr = ca.vertcat(ex, ey), ca.vertcat(px, py)
        self.derivative = ca.Function("arm_xdot", [self.x, self.u], [self.xdot])
        self.end_effector = ca.Function("arm_ee", [self.x], [self.ee_expr])
        q = self.x[:2]
        self.ee_jacobian = ca.Function("arm_ee_jac", [self.x], [ca.jacobian(self.ee_expr, q)])

    def rk4_step(self, dt: float, substeps: int = 1) -> ca.Function:
        """A CasADi Function (x, u) -> x⁺ with the same integrator as `TorchArm.step`."""
        h = dt / substeps
        x = self.x
        for _ in range(substeps):
            k1 = self.derivative(x, self.u)
            k2 = self.derivative(x + 0.5 * h * k1, self.u)
            k3 = self.derivative(x + 0.5 * h * k2, self.u)
            k4 = self.derivative(x + h * k3, self.u)
            x = x + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
            w = self.params.max_joint_speed
            if w is not None:
                x = ca.vertcat(x[:2], *(limit_speed(x[2 + i], w[i], CASADI_OPS) for i in range(2)))
        return ca.Function("arm_step", [self.x, self.u], [x])
