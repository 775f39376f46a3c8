"""The shipped systems and the barrier machinery: CasADi Lie derivatives against hand-derived ones,
relative-degree checks, the generic SSA against the arm's SSA filter (bitwise) and against a hand
formula, and the arm's HOCBF terms against finite differences along the arm's dynamics."""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from safefilters.barriers import FunctionBarrier, SymbolicBarrier, detect_relative_degree
from safefilters.qp import HalfPlaneQP
from safefilters.safety_index import SafetyIndexConfig, SymbolicSafetyIndex, index_ssa_filter
from safefilters.ssa import SSAConfig, SSAFilter
from safefilters.ssa_index import CapsulePairIndex
from safefilters.systems import (
    ArmDistanceBarrier,
    ArmIndexBarrier,
    ArmPairIndex,
    ArmPairSystem,
    ControlAffineSystem,
    DoubleIntegrator,
    Unicycle,
)
from slide.config import SceneConfig

CFG = SceneConfig()
RADII = (0.5, 0.3)


def obstacle_states(system, robot: np.ndarray, rng) -> np.ndarray:
    n, k = len(robot), system.obstacles.count
    return system.state(robot, rng.uniform(-1.5, 1.5, (n, k, 2)), rng.normal(0.0, 0.7, (n, k, 2)))


def test_double_integrator_lie_derivatives_equal_the_hand_derived_ones():
    """h_i = ‖p − o_i‖ − r_i − m: ḣ = n·w, ḧ = (|w|² − (n·w)²) / ‖p − o_i‖ + n·u (w = v − ȯ_i)."""
    rng = np.random.default_rng(0)
    system = DoubleIntegrator(radii=RADII)
    x = obstacle_states(system, rng.normal(0.0, 1.0, (300, 4)), rng)
    t = system.distance_barrier(margin=0.1).evaluate(x)
    p, v = x[:, None, 0:2], x[:, None, 2:4]
    o, od = x[:, 4:].reshape(-1, 2, 4)[..., 0:2], x[:, 4:].reshape(-1, 2, 4)[..., 2:4]
    r = p - o
    dist = np.linalg.norm(r, axis=-1)
    n, w = r / dist[..., None], v - od
    nw = (n * w).sum(-1)
    np.testing.assert_allclose(t.value, dist - np.array(RADII) - 0.1, atol=1e-12)
    np.testing.assert_allclose(t.lf, nw, atol=1e-12)
    np.testing.assert_allclose(t.lf2, ((w * w).sum(-1) - nw**2) / dist, atol=1e-10)
    np.testing.assert_allclose(t.lglf, n, atol=1e-12)
    assert isinstance(system, ControlAffineSystem)
    np.testing.assert_array_equal(system.g(x)[:, 2:4], np.broadcast_to(np.eye(2), (300, 2, 2)))  # dense g


def test_unicycle_lie_derivatives_equal_the_hand_derived_ones():
    """Look-ahead p = (x, y) + ℓ (cos θ, sin θ): ḣ = n·(ṗ − ȯ), ṗ = [[c, −ℓ s], [s, ℓ c]] (v, ω)."""
    rng = np.random.default_rng(1)
    ell = 0.3
    system = Unicycle(radii=RADII, lookahead=ell)
    x = obstacle_states(system, rng.normal(0.0, 1.0, (300, 3)), rng)
    t = system.distance_barrier(margin=0.2).evaluate(x)
    c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
    p = x[:, None, 0:2] + ell * np.stack([c, s], -1)[:, None]
    o, od = x[:, 3:].reshape(-1, 2, 4)[..., 0:2], x[:, 3:].reshape(-1, 2, 4)[..., 2:4]
    dist = np.linalg.norm(p - o, axis=-1)
    n = (p - o) / dist[..., None]
    jac = np.stack([np.stack([c, -ell * s], -1), np.stack([s, ell * c], -1)], -2)  # (B, 2, 2)
    np.testing.assert_allclose(t.value, dist - np.array(RADII) - 0.2, atol=1e-12)
    np.testing.assert_allclose(t.lf, -(n * od).sum(-1), atol=1e-12)
    np.testing.assert_allclose(t.lg, np.einsum("bki,bij->bkj", n, jac), atol=1e-12)
    # the same barrier from numpy callables and the system's batched f and g
    fb = FunctionBarrier(
        system, lambda z: system.distance_barrier(0.2).evaluate(z).value, _unicycle_jacobian(system), 2
    )
    tf = fb.evaluate(x)
    np.testing.assert_allclose(tf.lf, t.lf, atol=1e-12)
    np.testing.assert_allclose(tf.lg, t.lg, atol=1e-12)


def _unicycle_jacobian(system):
    h = system.obstacles.distances(system.point, system.obstacle_state, 0.2)
    jac = ca.Function("j", [system.dynamics.x], [ca.densify(ca.jacobian(h, system.dynamics.x))])
    return lambda z: np.stack([np.asarray(jac(row)) for row in z])


def test_relative_degree_is_detected_and_a_wrong_declaration_refused():
    di = DoubleIntegrator()
    x = di.dynamics.x
    both = ca.vertcat(1 - x[0], 1 - x[2])  # position (degree 2), velocity (degree 1)
    np.testing.assert_array_equal(detect_relative_degree(both, x, di.dynamics.f, di.dynamics.g), [2, 1])
    assert SymbolicBarrier(di, 1 - x[0]).relative_degree == 2
    assert SymbolicBarrier(di, 1 - x[2]).relative_degree == 1
    with pytest.raises(ValueError, match=r"relative degree 1 declared, but L_g h is identically zero in rows \[0\]"):
        SymbolicBarrier(di, 1 - x[0], relative_degree=1)
    with pytest.raises(
        ValueError, match=r"relative degree 2 declared, but L_g h is not identically zero in rows \[0\]"
    ):
        SymbolicBarrier(di, 1 - x[2], relative_degree=2)
    with pytest.raises(ValueError, match="different relative degrees"):
        SymbolicBarrier(di, both)
    with pytest.raises(ValueError, match="identically zero in rows"):
        SymbolicBarrier(di, ca.SX(1.0) + 0 * x[0])
    with pytest.raises(ValueError, match="state symbol only"):
        SymbolicBarrier(di, x[0] + ca.SX.sym("other"))
    uni = Unicycle(radii=(0.5,))
    d = uni.obstacles.centre_distances(uni.point, uni.obstacle_state)  # relative degree 1
    with pytest.raises(ValueError, match="k > 0 needs a distance of relative degree 2"):
        SymbolicSafetyIndex.from_distance(uni, d, 1.0, 0.1)
    assert SymbolicSafetyIndex.from_distance(uni, d, 1.0, 0.0).rows == 1


def test_generic_ssa_on_the_double_integrator_matches_the_hand_formula():
    """φ_i = D_i² − d_i² − k ḋ_i: L_g φ = −k n and L_f φ = −2 d ḋ − k (|w|² − ḋ²) / d; the SSA row
    L_g φ·u <= −η − L_f φ where φ >= 0, solved as a QP (the exact solver, checked in its own tests)."""
    rng = np.random.default_rng(2)
    system, k, margin, eta = DoubleIntegrator(radii=RADII, accel_limit=(1.0, 1.0)), 0.5, 0.2, 0.3
    x = obstacle_states(system, rng.normal(0.0, 1.0, (400, 4)), rng)
    u_nom = rng.normal(0.0, 1.0, (400, 2))
    index = system.safety_index(margin=margin, k=k)
    t = index.evaluate(x)
    r = x[:, None, 0:2] - x[:, 4:].reshape(-1, 2, 4)[..., 0:2]
    w = x[:, None, 2:4] - x[:, 4:].reshape(-1, 2, 4)[..., 2:4]
    d = np.linalg.norm(r, axis=-1)
    n = r / d[..., None]
    dd = (n * w).sum(-1)
    np.testing.assert_allclose(t.phi, (np.array(RADII) + margin) ** 2 - d**2 - k * dd, atol=1e-12)
    np.testing.assert_allclose(t.lf, -2 * d * dd - k * ((w * w).sum(-1) - dd**2) / d, atol=1e-10)
    np.testing.assert_allclose(t.lg, -k * n, atol=1e-12)
    f = index_ssa_filter(index, system.action_low, system.action_high, SafetyIndexConfig(eta=eta))
    u, rep = f.filter(x, u_nom)
    active = t.phi >= 0
    qp = HalfPlaneQP(system.action_low, system.action_high, f.qp.settings, 2)
    want, info = qp.solve(-k * n, -eta + 2 * d * dd + k * ((w * w).sum(-1) - dd**2) / d, active, u_nom)
    np.testing.assert_allclose(u, want, atol=1e-9)
    np.testing.assert_array_equal(rep.solver_status, info["status"])
    assert active.any() and (~active).any()
    np.testing.assert_array_equal(rep.safety_value, t.phi.max(axis=1))


def arm_states(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.empty((n, 8))
    x[:, [0, 4]] = rng.uniform(0.0, np.pi, (n, 2))
    x[:, [1, 5]] = rng.uniform(-2.6, 2.6, (n, 2))
    x[:, [2, 3, 6, 7]] = rng.normal(0.0, 2.0, (n, 4))
    return x


@pytest.mark.parametrize("method", ["ssa", "ssa-paper"])
def test_arm_ssa_through_the_generic_path_is_bitwise_the_direct_computation(method):
    """SSAFilter and index_ssa_filter(ArmPairIndex) against the index's rows handed straight to the QP
    (L_g φ·u <= −η − L_f φ where φ >= 0, priority φ), on random states of both arms."""
    robot = CFG.robot if method == "ssa" else replace(CFG.robot, torque_limit=(1e6, 1e6))
    config = SSAConfig() if method == "ssa" else SSAConfig(d_min=0.1, k=0.2, eta=0.01)
    x, u_nom = arm_states(3000, 3), np.random.default_rng(4).normal(0.0, 30.0, (3000, 2))
    terms = CapsulePairIndex(robot, CFG.human, config.d_min, config.k).evaluate(x[:, :4], x[:, 4:])
    qp = HalfPlaneQP(robot.torque_low, robot.torque_high, config.qp_settings(), 4)
    want, info = qp.solve(terms.lg, -config.eta - terms.lf, ~(terms.phi < 0), u_nom, priority=terms.phi)
    generic = index_ssa_filter(
        ArmPairIndex(robot, CFG.human, config.d_min, config.k),
        robot.torque_low,
        robot.torque_high,
        SafetyIndexConfig(eta=config.eta),
    )
    for f in (SSAFilter(robot, CFG.human, config), generic):
        u, rep = f.filter(x, u_nom)
        np.testing.assert_array_equal(u, want)
        np.testing.assert_array_equal(rep.solver_status, info["status"])
        np.testing.assert_array_equal(rep.safety_value, terms.phi.max(axis=1))
    assert len(set(info["status"])) >= 3  # passthrough, solved and relaxed items among them


def test_arm_barriers_derivatives_agree_with_finite_differences_along_the_dynamics():
    """ḣ of h = −φ, and ḋ, d̈ of h = d − D, against central differences along ẋ = f + g u of the arm
    pair system (states with the centre lines apart: d is not differentiable where they cross)."""
    x = arm_states(600, 5)
    system = ArmPairSystem(CFG.robot, CFG.human)
    dist = ArmDistanceBarrier(CFG.robot, CFG.human, 0.05)
    x = x[dist.evaluate(x).value.min(axis=1) + dist.safe_distance > 1e-3][:300]
    u = np.random.default_rng(6).uniform(-20.0, 20.0, (len(x), 2))
    xdot = system.f(x) + np.einsum("bnm,bm->bn", system.g(x), u)
    eps = 1e-6
    for barrier in (dist, ArmIndexBarrier(CFG.robot, CFG.human, 0.05, 0.05)):
        t, tp, tm = barrier.evaluate(x), barrier.evaluate(x + eps * xdot), barrier.evaluate(x - eps * xdot)
        first = t.lf if barrier is dist else t.lf + np.einsum("bpm,bm->bp", t.lg, u)
        np.testing.assert_allclose((tp.value - tm.value) / (2 * eps), first, atol=1e-5)
    t, tp, tm = dist.evaluate(x), dist.evaluate(x + eps * xdot), dist.evaluate(x - eps * xdot)
    np.testing.assert_allclose((tp.lf - tm.lf) / (2 * eps), t.lf2 + np.einsum("bpm,bm->bp", t.lglf, u), atol=1e-5)


def test_systems_refuse_bad_configuration():
    with pytest.raises(ValueError, match=r"radii\[1\]"):
        DoubleIntegrator(radii=(0.5, -1.0))
    with pytest.raises(ValueError, match="accel_limit"):
        DoubleIntegrator(accel_limit=(1.0, 0.0))
    with pytest.raises(ValueError, match="lookahead"):
        Unicycle(lookahead=0.0)
    with pytest.raises(ValueError, match=r"obstacle positions and velocities must both have shape \(B, 2, 2\)"):
        DoubleIntegrator(radii=RADII).state(np.zeros((3, 4)), np.zeros((3, 1, 2)), np.zeros((3, 1, 2)))
    with pytest.raises(ValueError, match="4 state columns"):
        ArmPairIndex(CFG.robot, CFG.human, 0.05, 0.05, robot_columns=(0, 1, 2))
    with pytest.raises(ValueError, match="at least 8 columns"):
        ArmIndexBarrier(CFG.robot, CFG.human, 0.05, 0.05).evaluate(np.zeros((2, 6)))
