"""The CBF-QP and HOCBF filters against closed forms and an independent cvxpy solve, and their
configuration errors.

CBF_CVXPY_EXAMPLES sets the number of random states of the cvxpy comparison (default 200).
"""

from __future__ import annotations

import os

import casadi as ca
import cvxpy as cp
import numpy as np
import pytest

from safefilters.barriers import SymbolicBarrier
from safefilters.cbf import CBFConfig, CBFFilter, HOCBFConfig, HOCBFFilter
from safefilters.interface import STATUS_PASSTHROUGH, STATUS_RELAXED, STATUS_SOLVED
from safefilters.systems import DoubleIntegrator, SymbolicSystem, Unicycle

CVXPY_EXAMPLES = int(os.environ.get("CBF_CVXPY_EXAMPLES", 200))
FREE = DoubleIntegrator(accel_limit=(1e3, 1e3))  # no obstacle, a box the projections stay inside
BOXED = DoubleIntegrator(accel_limit=(1.0, 2.0))


def half_plane_barriers(system, a: np.ndarray, c: float):
    """h = c − a·v (relative degree 1) and h = c − a·p (relative degree 2) of the double integrator."""
    x = system.dynamics.x
    a_dm = ca.DM(a)
    return (
        SymbolicBarrier(system, c - ca.dot(a_dm, x[2:4]), relative_degree=1),
        SymbolicBarrier(system, c - ca.dot(a_dm, x[0:2]), relative_degree=2),
    )


def w_projection(u_nom, a, b, w_diag):
    """Closed form: the W-nearest point to u_nom of the half-plane a·u <= b (W diagonal)."""
    excess = np.maximum(u_nom @ a - b, 0.0)
    winv_a = a / w_diag
    return u_nom - (excess / (a @ winv_a))[:, None] * winv_a


def test_cbf_and_hocbf_equal_the_closed_form_projection_onto_the_half_plane():
    rng = np.random.default_rng(0)
    n, w = 400, np.array([1.0, 3.0])
    x = rng.normal(0.0, 1.0, (n, 4))
    u_nom = rng.normal(0.0, 3.0, (n, 2))
    a = np.array([0.6, -0.8])
    c, alpha, a1, a2 = 0.3, 1.7, 0.9, 2.5
    deg1, deg2 = half_plane_barriers(FREE, a, c)
    cfg = dict(weights=tuple(w))
    u1, r1 = CBFFilter(deg1, FREE.action_low, FREE.action_high, CBFConfig(alpha=alpha, **cfg)).filter(x, u_nom)
    # a·u <= α (c − a·v)
    np.testing.assert_allclose(u1, w_projection(u_nom, a, alpha * (c - x[:, 2:4] @ a), w), rtol=0, atol=1e-9)
    hocbf = HOCBFFilter(deg2, FREE.action_low, FREE.action_high, HOCBFConfig(alpha1=a1, alpha2=a2, **cfg))
    u2, r2 = hocbf.filter(x, u_nom)
    # ḧ + (α₁ + α₂) ḣ + α₁ α₂ h >= 0 with ḣ = −a·v, ḧ = −a·u
    b2 = a1 * a2 * (c - x[:, 0:2] @ a) - (a1 + a2) * (x[:, 2:4] @ a)
    np.testing.assert_allclose(u2, w_projection(u_nom, a, b2, w), rtol=0, atol=1e-9)
    for r, u in ((r1, u1), (r2, u2)):
        moved = np.any(u != u_nom, axis=1)
        assert np.all(r.solver_status[moved] == STATUS_SOLVED) and np.all(r.solver_status[~moved] == STATUS_PASSTHROUGH)
        assert 0 < moved.sum() < n
    np.testing.assert_allclose(r1.safety_value, c - x[:, 2:4] @ a, atol=1e-12)  # min over rows of h
    np.testing.assert_allclose(r2.extras["residual"][:, 0], u2 @ a - b2, atol=1e-9)


def test_cbf_and_hocbf_with_the_box_equal_the_separable_closed_form():
    """An axis-aligned half-plane u_1 <= b and the box [low, high]: the answer is (clip(min(u_1, b)),
    clip(u_2)); where b < low_1 no action meets it and the least violation is u_1 = low_1 (relaxed)."""
    rng = np.random.default_rng(1)
    n = 400
    x = rng.normal(0.0, 1.0, (n, 4))
    u_nom = rng.normal(0.0, 3.0, (n, 2))
    low, high = BOXED.action_low, BOXED.action_high
    deg1, deg2 = half_plane_barriers(BOXED, np.array([1.0, 0.0]), 0.2)
    alpha, a1, a2 = 2.0, 1.0, 3.0
    bounds = {
        "cbf": (CBFFilter(deg1, low, high, CBFConfig(alpha=alpha)), alpha * (0.2 - x[:, 2])),
        "hocbf": (
            HOCBFFilter(deg2, low, high, HOCBFConfig(alpha1=a1, alpha2=a2)),
            a1 * a2 * (0.2 - x[:, 0]) - (a1 + a2) * x[:, 2],
        ),
    }
    for f, b in bounds.values():
        u, rep = f.filter(x, u_nom)
        want = np.stack(
            [np.clip(np.minimum(u_nom[:, 0], b), low[0], high[0]), np.clip(u_nom[:, 1], low[1], high[1])], 1
        )
        np.testing.assert_allclose(u, want, rtol=0, atol=1e-9)
        infeasible = b < low[0]
        assert infeasible.any() and np.all(rep.solver_status[infeasible] == STATUS_RELAXED)
        assert np.all(rep.fallback_used == infeasible)
        np.testing.assert_allclose(rep.extras["violation"][infeasible], (low[0] - b)[infeasible], atol=1e-9)


class CvxpyQP:
    """min ||u − u_nom||²_W (W diagonal) s.t. A u <= c, box, in cvxpy/Clarabel; infeasible: the lexicographic
    relaxation (least worst violation t* of the unit-normalised rows, then nearest with every row moved out
    by t* + 1e-10: a margin that keeps the second stage's set non-empty for the interior-point solver, and
    that moves its answer by 1e-10 / sin(angle) where a row meets a box edge at a small angle)."""

    def __init__(self, rows: int, low, high, w):
        m = len(low)
        self.u, self.t = cp.Variable(m), cp.Variable()
        self.a, self.c, self.level = cp.Parameter((rows, m)), cp.Parameter(rows), cp.Parameter()
        self.nom, self.root_w = cp.Parameter(m), np.sqrt(w)  # nom holds √W u_nom (the cost stays DPP)
        box = [self.u >= low, self.u <= high]
        cost = cp.sum_squares(cp.multiply(self.root_w, self.u) - self.nom)
        self.hard = cp.Problem(cp.Minimize(cost), [self.a @ self.u <= self.c, *box])
        self.lp = cp.Problem(cp.Minimize(self.t), [self.a @ self.u - self.c <= self.t, *box])
        self.soft = cp.Problem(cp.Minimize(cost), [self.a @ self.u - self.c <= self.level, *box])
        self.opts = dict(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)

    def solve(self, a, c, u_nom):
        norm = np.linalg.norm(a, axis=1)
        self.a.value, self.c.value, self.nom.value = a / norm[:, None], c / norm, self.root_w * u_nom
        self.hard.solve(**self.opts)
        if self.hard.status == cp.OPTIMAL:
            return self.u.value, False
        self.lp.solve(**self.opts)
        self.level.value = self.t.value + 1e-10
        self.soft.solve(**self.opts)
        return self.u.value, True


def smallest_sine(a: np.ndarray) -> float:
    """The smallest |sin| of the angle between two of the lines a_k·u = c_k and the box edges (not parallel)."""
    n = np.concatenate([a / np.linalg.norm(a, axis=1)[:, None], np.eye(2)])
    i, j = np.triu_indices(len(n), 1)
    sines = np.abs(n[i, 0] * n[j, 1] - n[i, 1] * n[j, 0])
    return float(sines[sines > 0].min())


def random_obstacle_states(system, n: int, rng) -> np.ndarray:
    k, d = system.obstacles.count, system.state_dim - system.obstacles.state_dim
    robot = rng.normal(0.0, 1.0, (n, d))
    return system.state(robot, rng.uniform(-1.5, 1.5, (n, k, 2)), rng.normal(0.0, 0.5, (n, k, 2)))


@pytest.mark.filterwarnings("ignore:Solution may be inaccurate")  # the relaxed stage's set is often one point
@pytest.mark.parametrize("kind", ["cbf", "hocbf"])
def test_cbf_and_hocbf_agree_with_cvxpy_on_random_states(kind):
    rng = np.random.default_rng(2 if kind == "cbf" else 3)
    w = np.array([1.0, 2.0])
    if kind == "cbf":  # the unicycle's look-ahead distance, relative degree 1
        system = Unicycle(radii=(0.5, 0.3), low=(-1.0, -2.0), high=(1.0, 2.0))
        barrier, alpha = system.distance_barrier(0.25), 1.5
        f = CBFFilter(barrier, system.action_low, system.action_high, CBFConfig(alpha=alpha, weights=tuple(w)))
    else:  # the double integrator's distance, relative degree 2
        system = DoubleIntegrator(radii=(0.5, 0.3), accel_limit=(1.0, 2.0))
        barrier, a1, a2 = system.distance_barrier(0.1), 1.2, 2.0
        f = HOCBFFilter(
            barrier, system.action_low, system.action_high, HOCBFConfig(alpha1=a1, alpha2=a2, weights=tuple(w))
        )
    x = random_obstacle_states(system, CVXPY_EXAMPLES, rng)
    u_nom = rng.normal(0.0, 2.0, (CVXPY_EXAMPLES, 2))
    u, rep = f.filter(x, u_nom)
    t = barrier.evaluate(x)
    if kind == "cbf":  # L_f h + L_g h u >= −α h
        a, c = -t.lg, t.lf + alpha * t.value
    else:  # L_f² h + L_g L_f h u + (α₁ + α₂) L_f h + α₁ α₂ h >= 0
        a, c = -t.lglf, t.lf2 + (a1 + a2) * t.lf + a1 * a2 * t.value
    ref = CvxpyQP(barrier.rows, system.action_low, system.action_high, w)
    worst = lambda i, v: np.max((a[i] @ v - c[i]) / np.linalg.norm(a[i], axis=1))  # noqa: E731
    for i in range(CVXPY_EXAMPLES):  # one cvxpy problem per item: the reference is a per-item solver
        want, relaxed = ref.solve(a[i], c[i], u_nom[i])
        assert relaxed == (rep.solver_status[i] == STATUS_RELAXED), i
        tol = 1e-6
        if relaxed:  # the least worst violation, then the nearest; cvxpy's margin moves a vertex by 1e-10 / sin
            assert worst(i, u[i]) <= ref.t.value + 1e-9, i
            tol += 2e-10 / smallest_sine(a[i])
        np.testing.assert_allclose(u[i], want, rtol=0, atol=tol, err_msg=f"item {i}")
    assert {STATUS_SOLVED, STATUS_PASSTHROUGH, STATUS_RELAXED} <= set(rep.solver_status)


def test_configs_refuse_bad_gains_and_the_wrong_relative_degree():
    deg1, deg2 = half_plane_barriers(FREE, np.array([1.0, 0.0]), 0.0)
    for bad in (0.0, -1.0, np.nan, "1"):
        with pytest.raises(ValueError, match="alpha"):
            CBFConfig(alpha=bad)
        with pytest.raises(ValueError, match="alpha2"):
            HOCBFConfig(alpha2=bad)
    with pytest.raises(ValueError, match="W must be"):
        CBFConfig(weights=(1.0, -1.0))
    with pytest.raises(ValueError, match="relative degree 1"):
        CBFFilter(deg2, FREE.action_low, FREE.action_high)
    with pytest.raises(ValueError, match="relative degree 2"):
        HOCBFFilter(deg1, FREE.action_low, FREE.action_high)


def point_mass_3d(limit: float):
    """ṗ = v, v̇ = u in 3-D (m = 3), |u_i| <= limit."""
    x = ca.SX.sym("x", 6)
    g = ca.vertcat(ca.SX.zeros(3, 3), ca.SX.eye(3))
    return x, SymbolicSystem(x, f=ca.vertcat(x[3:6], ca.SX.zeros(3)), g=g, low=[-limit] * 3, high=[limit] * 3)


def test_three_actions_use_osqp_and_equal_the_closed_forms():
    """m = 3: the exact solver is refused clearly; "auto" takes OSQP, which meets the projection onto a
    velocity half-plane and, where the half-plane misses the box, the least violation (u_1 = low_1)
    with the other actions clipped."""
    x, system = point_mass_3d(1e3)
    a = np.array([0.48, -0.6, 0.64])
    barrier = SymbolicBarrier(system, 0.3 - ca.dot(ca.DM(a), x[3:6]), relative_degree=1)
    with pytest.raises(ValueError, match="exact solver is for m = 2 actions; with m = 3 use solver='osqp'"):
        CBFFilter(barrier, system.action_low, system.action_high, CBFConfig(solver="exact"))
    with pytest.raises(ValueError, match=r"weights must have 3 entries \(the diagonal of W\), got \(2,\)"):
        CBFFilter(barrier, system.action_low, system.action_high, CBFConfig(weights=(1.0, 1.0)))
    rng = np.random.default_rng(5)
    xs, u_nom = rng.normal(0.0, 1.0, (100, 6)), rng.normal(0.0, 3.0, (100, 3))
    w = np.array([1.0, 2.0, 0.5])
    u, rep = CBFFilter(barrier, system.action_low, system.action_high, CBFConfig(alpha=1.3, weights=tuple(w))).filter(
        xs, u_nom
    )
    np.testing.assert_allclose(u, w_projection(u_nom, a, 1.3 * (0.3 - xs[:, 3:6] @ a), w), rtol=0, atol=1e-7)
    assert set(rep.solver_status) == {STATUS_SOLVED, STATUS_PASSTHROUGH}
    x, boxed = point_mass_3d(1.0)
    wall = SymbolicBarrier(boxed, -2.0 - x[3], relative_degree=1)  # u_1 <= α (−2 − v_1)
    u, rep = CBFFilter(wall, boxed.action_low, boxed.action_high).filter(xs, u_nom)
    b = -2.0 - xs[:, 3]
    want = np.column_stack([np.clip(np.minimum(u_nom[:, 0], b), -1, 1), np.clip(u_nom[:, 1:], -1, 1)])
    infeasible = b < -1.0
    np.testing.assert_allclose(u, want, rtol=0, atol=1e-7)
    assert infeasible.any() and np.all((rep.solver_status == STATUS_RELAXED) == infeasible)
    assert np.all(rep.fallback_used == infeasible)


@pytest.mark.filterwarnings("ignore:Solution may be inaccurate")
def test_three_actions_hocbf_agrees_with_cvxpy_on_random_states():
    """Two spheres, HOCBF h_i = ‖p − c_i‖ − r_i, against cvxpy: the hard QP (OSQP) and the relaxed
    one (least-violation LP, then SLSQP) to 1e-6, relaxed items missing their worst row by no more
    than cvxpy's least violation."""
    x, system = point_mass_3d(1.0)
    centres, radii = np.array([[0.8, 0.0, 0.0], [0.0, 0.9, 0.3]]), np.array([0.5, 0.4])
    h = ca.vertcat(*[ca.norm_2(x[0:3] - ca.DM(c)) - r for c, r in zip(centres, radii)])
    barrier, w = SymbolicBarrier(system, h, relative_degree=2), np.array([1.0, 2.0, 1.5])
    f = HOCBFFilter(barrier, system.action_low, system.action_high, HOCBFConfig(alpha1=1.5, weights=tuple(w)))
    rng = np.random.default_rng(6)
    n = CVXPY_EXAMPLES // 2
    xs = np.column_stack([rng.uniform(-0.8, 1.6, (n, 3)), rng.normal(0.0, 1.0, (n, 3))])
    u_nom = rng.normal(0.0, 1.5, (n, 3))
    u, rep = f.filter(xs, u_nom)
    t = barrier.evaluate(xs)
    a, c = -t.lglf, t.lf2 + 2.5 * t.lf + 1.5 * t.value
    ref = CvxpyQP(2, system.action_low, system.action_high, w)
    for i in range(n):
        want, relaxed = ref.solve(a[i], c[i], u_nom[i])
        assert relaxed == (rep.solver_status[i] == STATUS_RELAXED), i
        if relaxed:
            assert np.max((a[i] @ u[i] - c[i]) / np.linalg.norm(a[i], axis=1)) <= ref.t.value + 1e-9, i
        np.testing.assert_allclose(u[i], want, rtol=0, atol=1e-6, err_msg=f"item {i}")
    assert {STATUS_SOLVED, STATUS_PASSTHROUGH, STATUS_RELAXED} <= set(rep.solver_status)
