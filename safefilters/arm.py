"""The two-link planar arm without gravity: `M(q) q̈ + C(q, q̇) q̇ = B u`, |q̇_i| <= ω_i.

One definition of the arm, written once over a math backend (`sin`, `cos` and elementwise
arithmetic), and evaluated symbolically with CasADi (controllers, Jacobians, `CasadiArm`), batched
with numpy (`NUMPY_OPS`) and batched with torch (simulation, training: `safefilters.arm_torch`, the
only part that needs torch). Angles are in the arm's base frame; positions in the world frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

from .interface import check_number

__all__ = [
    "ArmParams",
    "CASADI_OPS",
    "NUMPY_OPS",
    "CasadiArm",
    "limit_speed",
    "mass_matrix_entries",
    "coriolis_terms",
    "forward_dynamics",
    "inverse_dynamics",
    "kinematics",
    "ee_jacobian",
    "ee_jacobian_dot_qd",
    "kinetic_energy",
]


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

    def __post_init__(self):
        """Every field finite; lengths, masses, radius, torque and speed limits > 0, friction >= 0."""
        _check_pair("base", self.base)
        check_number("ArmParams.base_angle", self.base_angle)
        _check_pair("link_lengths", self.link_lengths, positive=True)
        _check_pair("link_masses", self.link_masses, positive=True)
        check_number("ArmParams.link_radius", self.link_radius, 0.0, strict_low=True)
        _check_pair("torque_limit", self.torque_limit, positive=True)
        if self.max_joint_speed is not None:
            _check_pair("max_joint_speed", self.max_joint_speed, positive=True)
        _check_pair("joint_friction", self.joint_friction, low=0.0)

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


def _check_pair(name: str, value: Any, low: float = -np.inf, positive: bool = False) -> None:
    """A ValueError naming the field unless value is two finite numbers, each > 0 (positive) or >= low."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise ValueError(f"ArmParams.{name} must be a pair of numbers (one per joint or axis), got {value!r}")
    for i, v in enumerate(value):
        check_number(f"ArmParams.{name}[{i}]", v, 0.0 if positive else low, strict_low=positive)


# --- backend-generic formulas (the one definition) ---------------------------------------------

# batched float64 arrays; `safefilters.arm_torch.TORCH_OPS` is the torch backend
NUMPY_OPS = SimpleNamespace(sin=np.sin, cos=np.cos, clip=np.clip)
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
    p: ArmParams, q2, qd1, qd2, u1, u2, ops: Any, friction: tuple[Any, Any] | None = None
) -> tuple[Any, Any]:
    """Joint accelerations q̈ = M⁻¹ (u − C q̇ − b q̇), with B = I (b: viscous friction, often 0;
    `friction` overrides the arm's b, e.g. per batch row when two arms share one integration).
    No gravity in the plane, so nothing depends on q1 (as for `inverse_dynamics`)."""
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
        qdd = forward_dynamics(self.params, q2, qd1, qd2, self.u[0], self.u[1], CASADI_OPS)
        w = self.params.max_joint_speed or (None, None)
        self.xdot = ca.vertcat(limit_speed(qd1, w[0], CASADI_OPS), limit_speed(qd2, w[1], CASADI_OPS), *qdd)
        ex, ey, px, py = kinematics(self.params, q1, q2, CASADI_OPS)
        self.elbow_expr, self.ee_expr = ca.vertcat(ex, ey), ca.vertcat(px, py)
        self.derivative = ca.Function("arm_xdot", [self.x, self.u], [self.xdot])
        self.end_effector = ca.Function("arm_ee", [self.x], [self.ee_expr])
        q = self.x[:2]
        self.ee_jacobian = ca.Function("arm_ee_jac", [self.x], [ca.jacobian(self.ee_expr, q)])

    def rk4_step(self, dt: float, substeps: int = 1) -> ca.Function:
        """A CasADi Function (x, u) -> x⁺ with the same integrator as `safefilters.arm_torch.TorchArm.step`."""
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
