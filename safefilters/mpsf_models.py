"""Predictive models for `safefilters.mpsf`: from any control-affine system, the 1-D double integrator against a
wall, and a two-link arm beside a moving obstacle arm (capsule clearance, the obstacle extrapolated).
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np

from .arm import CASADI_OPS, ArmParams, CasadiArm, kinematics
from .interface import check_number
from .mpsf import MPSFConfig, PredictiveModel
from .systems.base import ControlAffineSystem, SymbolicSystem

__all__ = [
    "ARM_MPSF_CONFIG",
    "ARM_MPSF_SUBSTEPS",
    "arm_model",
    "capsule_clearances",
    "double_integrator_model",
    "model_from_system",
    "point_segment_distance",
    "rk4_zoh",
]


# The arm scene's filter (method `mpsf`): a 0.6 s horizon at the 0.1 s control period (the robot brakes from its top
# speed in about 0.2 s, and a longer constant-velocity extrapolation of the person only adds pessimism), a 2 cm
# clearance margin over the capsules, interior-point tolerance 1e-6 (the linearisation's error is far larger), a
# plan regularisation of 1e-3 (a trust region for the real-time iteration), and the nominal kept when the plan's
# u_0 is within 1e-3 of the box (0.02 N·m) of it. Prediction with 2 RK4 substeps per period (the plant uses 8).
ARM_MPSF_CONFIG = MPSFConfig(
    horizon=6, margin=0.02, tolerance=1e-6, regularization=1e-3, passthrough_tol=1e-3, feasibility_tol=1e-5
)
ARM_MPSF_SUBSTEPS = 2


def rk4_zoh(system: ControlAffineSystem, dt: float, substeps: int = 1) -> ca.Function:
    """(x, u) -> x⁺: `substeps` RK4 steps of ẋ = f(x) + g(x) u over one period `dt`, u held (zero-order hold).
    Exact for a system whose solution is a polynomial of degree <= 4 in time (e.g. a double integrator)."""
    dyn = system.symbolic()
    if dyn is None:
        raise ValueError("the system has no symbolic form (symbolic() is None): give the model a step function")
    u = ca.SX.sym("u", dyn.action_dim)
    xdot = ca.Function("xdot", [dyn.x, u], [dyn.xdot(u)])
    h, x = dt / substeps, dyn.x
    for _ in range(substeps):
        k1 = xdot(x, u)
        k2 = xdot(x + 0.5 * h * k1, u)
        k3 = xdot(x + 0.5 * h * k2, u)
        k4 = xdot(x + h * k3, u)
        x = x + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("step", [dyn.x, u], [x])


def model_from_system(
    system: ControlAffineSystem,
    dt: float,
    barrier: ca.Function,
    terminal: ca.Function,
    emergency: Callable[[np.ndarray, np.ndarray], np.ndarray],
    substeps: int = 1,
    state_columns: tuple[int, ...] | None = None,
    param_columns: tuple[int, ...] = (),
) -> PredictiveModel:
    """The predictive model of a control-affine system with a symbolic form, discretised by `rk4_zoh`."""
    check_number("dt", dt, 0.0, strict_low=True)
    return PredictiveModel(
        rk4_zoh(system, dt, substeps),
        barrier,
        terminal,
        system.action_low,
        system.action_high,
        emergency,
        dt,
        state_columns,
        param_columns,
        getattr(system, "name", "system"),
    )


def double_integrator_model(
    a_max: float, x_max: float, dt: float, braking_steps: int, margin: float = 0.0
) -> PredictiveModel:
    """State (p, v), action a in [−a_max, a_max], ṗ = v, v̇ = a, held over each period; constraint p <= x_max at
    the sample times (barrier h = x_max − p).

    Terminal set: the states from which full braking (a = −a_max) keeps the sampled positions p_j = p + j v dt −
    a_max dt² j² / 2 below x_max for j = 0..K (K = `braking_steps`), with v <= (K + ½) a_max dt so that the largest
    braking position is among them: exactly the viable set of the sampled system at those speeds (its rows are
    affine: the QP is exact), and control invariant (braking keeps it). With `margin` the braking set is that of
    the wall at x_max − margin: the terminal set of a filter that keeps `MPSFConfig.margin` = margin (without it
    the terminal set would admit states the tightened stage rows then reject). Emergency: a = −a_max sign(v).
    """
    check_number("a_max", a_max, 0.0, strict_low=True)
    check_number("x_max", x_max)
    check_number("margin", margin, 0.0)
    if not isinstance(braking_steps, (int, np.integer)) or braking_steps < 0:
        raise ValueError(f"braking_steps must be a non-negative integer, got {braking_steps!r}")
    x = ca.SX.sym("x", 2)
    system = SymbolicSystem(x, ca.vertcat(x[1], 0), ca.vertcat(0, 1), [-a_max], [a_max], "double_integrator")
    p, t = ca.SX.sym("p", 0), ca.SX.sym("t")
    barrier = ca.Function("wall", [x, p, t], [x_max - x[0]])
    j = np.arange(braking_steps + 1)
    braking = x_max - margin - (x[0] + ca.DM(j * dt) * x[1] - ca.DM(a_max * dt**2 * j**2 / 2))
    terminal = ca.Function("braking_set", [x, p, t], [ca.vertcat(braking, (braking_steps + 0.5) * a_max * dt - x[1])])

    def brake(xs: np.ndarray, _p: np.ndarray) -> np.ndarray:
        return -a_max * np.sign(xs[:, 1:2])

    return model_from_system(system, dt, barrier, terminal, brake)


def point_segment_distance(point: ca.SX | ca.DM, a: ca.SX | ca.DM, b: ca.SX | ca.DM) -> ca.SX:
    """Distance from `point` to the segment a-b (2-D CasADi expressions)."""
    e = b - a
    s = ca.fmin(ca.fmax(ca.dot(point - a, e) / ca.dot(e, e), 0), 1)
    gap = point - a - s * e
    return ca.sqrt(ca.dot(gap, gap) + 1e-12)


def _links(params: ArmParams, q1, q2) -> list[tuple[ca.SX | ca.DM, ca.SX]]:
    ex, ey, px, py = kinematics(params, q1, q2, CASADI_OPS)
    base, elbow, ee = ca.DM(params.base), ca.vertcat(ex, ey), ca.vertcat(px, py)
    return [(base, elbow), (elbow, ee)]


def capsule_clearances(robot: ArmParams, obstacle: ArmParams, q_robot: ca.SX, q_obstacle: ca.SX) -> ca.SX:
    """(4,): the clearance of robot link i and obstacle link j (pair 2 i + j): the centre-line segments' distance
    minus both radii. In the plane two segments that do not cross are closest at an endpoint of one of them, so
    the distance is the least of the four endpoint-to-segment distances; crossing centre lines (an overlap deeper
    than both radii, a collision already) are not detected and read as the endpoint distance."""
    out = []
    for p0, p1 in _links(robot, q_robot[0], q_robot[1]):
        for r0, r1 in _links(obstacle, q_obstacle[0], q_obstacle[1]):
            d = ca.fmin(
                ca.fmin(point_segment_distance(p0, r0, r1), point_segment_distance(p1, r0, r1)),
                ca.fmin(point_segment_distance(r0, p0, p1), point_segment_distance(r1, p0, p1)),
            )
            out.append(d - robot.link_radius - obstacle.link_radius)
    return ca.vertcat(*out)


def arm_model(
    robot: ArmParams,
    obstacle: ArmParams,
    dt: float,
    substeps: int = 2,
    rest_speed: float = 0.05,
    state_columns: tuple[int, ...] = (0, 1, 2, 3),
    param_columns: tuple[int, ...] = (4, 5, 6, 7),
) -> PredictiveModel:
    """The robot arm (state (q, q̇), torques in its box) beside an obstacle arm measured at (q_o, q̇_o).

    Prediction: the robot by its own RK4 (`CasadiArm.rk4_step` at `substeps`), the obstacle's joints at their
    measured velocity (constant-velocity extrapolation, q_o + t q̇_o). Barrier: the four link-pair capsule
    clearances (m). Terminal set: the robot at rest, |q̇_i| <= `rest_speed` rad/s. Emergency action: full braking,
    torque −τ_max sign(q̇) per joint.
    """
    check_number("rest_speed", rest_speed, 0.0, strict_low=True)
    arm = CasadiArm(robot)
    x, p, t = ca.SX.sym("x", 4), ca.SX.sym("p", 4), ca.SX.sym("t")
    q_obstacle = p[:2] + t * p[2:]
    barrier = ca.Function("clearance", [x, p, t], [capsule_clearances(robot, obstacle, x[:2], q_obstacle)])
    qd = x[2:]
    terminal = ca.Function("at_rest", [x, p, t], [ca.vertcat(rest_speed - qd, rest_speed + qd)])
    limit = np.asarray(robot.torque_limit, dtype=float)

    def brake(xs: np.ndarray, _p: np.ndarray) -> np.ndarray:
        return -limit * np.sign(xs[:, 2:4])

    return PredictiveModel(
        arm.rk4_step(dt, substeps),
        barrier,
        terminal,
        robot.torque_low,
        robot.torque_high,
        brake,
        dt,
        tuple(state_columns),
        tuple(param_columns),
        "arm",
    )
