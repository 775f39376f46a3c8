"""The exact 2-D QP solver and its lexicographic relaxation against cvxpy (CLARABEL, tight tolerances)."""

import cvxpy as cp
import numpy as np
import pytest

from safefilters.qp import feasible_2d
from safefilters.qp_exact import min_max_violation_2d, solve_qp_2d, solve_relaxed_2d

LOW, HIGH = np.array([-20.0, -20.0]), np.array([20.0, 20.0])
TIGHT = dict(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)


def random_problems(n, seed, p=4):
    """Unit-norm rows (as the filter gives them), random offsets and nominal actions, some rows off."""
    rng = np.random.default_rng(seed)
    g = rng.normal(size=(n, p, 2))
    g /= np.linalg.norm(g, axis=-1, keepdims=True)
    h = rng.normal(0, 12.0, (n, p))
    on = rng.uniform(size=(n, p)) < 0.7
    nominal = rng.uniform(-35, 35, (n, 2))
    return g, h, on, nominal


def cvxpy_hard(w, g, h, on, nominal):
    u = cp.Variable(2)
    rows = np.flatnonzero(on)
    cons = [u >= LOW, u <= HIGH] + ([g[rows] @ u <= h[rows]] if rows.size else [])
    prob = cp.Problem(cp.Minimize(cp.quad_form(u - nominal, w)), cons)
    prob.solve(**TIGHT)
    return prob.status, u.value


def cvxpy_lexicographic(w, g, h, on, nominal):
    """Stage 1: least worst violation (LP); stage 2: nearest point at that violation (QP)."""
    rows = np.flatnonzero(on)
    u, v = cp.Variable(2), cp.Variable()
    cp.Problem(cp.Minimize(v), [u >= LOW, u <= HIGH, g[rows] @ u - h[rows] <= v]).solve(**TIGHT)
    vstar = float(v.value)
    u2 = cp.Variable(2)
    prob = cp.Problem(
        cp.Minimize(cp.quad_form(u2 - nominal, w)), [u2 >= LOW, u2 <= HIGH, g[rows] @ u2 <= h[rows] + vstar + 1e-10]
    )
    prob.solve(**TIGHT)
    return vstar, u2.value


@pytest.mark.parametrize("w", [np.eye(2), np.array([[2.0, 0.5], [0.5, 1.0]])])
def test_hard_qp_matches_cvxpy_where_feasible(w):
    g, h, on, nominal = random_problems(400, 1)
    u, found = solve_qp_2d(w, nominal, g, h, on, LOW, HIGH)
    feas = feasible_2d(g, h, on, LOW, HIGH)
    np.testing.assert_array_equal(found, feas)
    assert 0.2 < feas.mean() < 0.95
    for i in np.flatnonzero(feas):
        status, ref = cvxpy_hard(w, g[i], h[i], on[i], nominal[i])
        assert status == cp.OPTIMAL
        np.testing.assert_allclose(u[i], ref, atol=1e-6, err_msg=str(i))
    assert np.isnan(u[~feas]).all()


def test_thin_strips_against_the_box_match_cvxpy():
    """Rows nearly parallel to a box edge, leaving a strip of 1e-3..1e-6 N·m inside the box."""
    rng = np.random.default_rng(2)
    n = 300
    tilt = 10.0 ** rng.uniform(-6, -1, n)
    g = np.zeros((n, 4, 2))
    g[:, 0] = np.stack([tilt, -np.ones(n)], -1) / np.sqrt(1 + tilt[:, None] ** 2)  # -u2 + tilt u1 <= h
    width = 10.0 ** rng.uniform(-6, -3, n)
    h = np.zeros((n, 4))
    h[:, 0] = (-HIGH[1] + width) / np.sqrt(1 + tilt**2)  # u2 >= 20 - width (at u1 = 0)
    on = np.zeros((n, 4), bool)
    on[:, 0] = True
    nominal = rng.uniform(-30, 30, (n, 2))
    u, found = solve_qp_2d(np.eye(2), nominal, g, h, on, LOW, HIGH)
    feas = feasible_2d(g, h, on, LOW, HIGH)
    np.testing.assert_array_equal(found, feas)
    for i in np.flatnonzero(feas):
        status, ref = cvxpy_hard(np.eye(2), g[i], h[i], on[i], nominal[i])
        np.testing.assert_allclose(u[i], ref, atol=1e-6, err_msg=str(i))


def test_relaxation_is_least_violation_then_nearest():
    g, h, on, nominal = random_problems(400, 3)
    h = h - 25.0  # mostly infeasible
    infeasible = ~feasible_2d(g, h, on, LOW, HIGH) & on.any(1)
    assert infeasible.sum() > 100
    idx = np.flatnonzero(infeasible)
    u, v = solve_relaxed_2d(np.eye(2), nominal[idx], g[idx], h[idx], on[idx], LOW, HIGH)
    for k, i in enumerate(idx):
        vref, uref = cvxpy_lexicographic(np.eye(2), g[i], h[i], on[i], nominal[i])
        assert abs(v[k] - vref) < 1e-7, (i, v[k], vref)
        np.testing.assert_allclose(u[k], uref, atol=1e-5, err_msg=str(i))
        worst = (g[i][on[i]] @ u[k] - h[i][on[i]]).max()
        assert worst <= vref + 1e-7  # the answer's worst violation is the least possible


def test_min_max_violation_against_brute_force_grid():
    """v* below every point of a fine grid of the box, and attained (independent of any LP solver)."""
    g, h, on, _ = random_problems(50, 4)
    v, u = min_max_violation_2d(g, h, on, LOW, HIGH)
    grid = np.stack(np.meshgrid(np.linspace(-20, 20, 401), np.linspace(-20, 20, 401)), -1).reshape(-1, 2)
    for i in range(50):
        if not on[i].any():
            assert v[i] == -np.inf
            continue
        rows = np.flatnonzero(on[i])
        on_grid = (grid @ g[i, rows].T - h[i, rows]).max(1)
        assert v[i] <= on_grid.min() + 1e-12
        assert abs((g[i, rows] @ u[i] - h[i, rows]).max() - v[i]) < 1e-9
        assert np.all(u[i] >= LOW) and np.all(u[i] <= HIGH)
