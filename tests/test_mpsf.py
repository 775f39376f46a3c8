"""The predictive safety filter against independent references.

Known answer: the 1-D double integrator (p, v), |a| <= A under zero-order hold at dt, constraint p <= X at the
sample times. Its exact viable set, derived in closed form below and checked against a long-horizon LP (HiGHS),
is what the filter must keep: MPSF_FUZZ_STARTS fuzzed starts inside it (300 by default; 10,000 for the full
check) with random nominal actions, closed loop until they stop, stay inside it, and none is refused.

Closed form. Full braking from (p, v) gives v_k = v − k A dt and the sampled positions
p_k = p + k v dt − A dt² k² / 2 (the sum of v_i dt − A dt² / 2). Every admissible sequence reaches at least these
positions (p_k = p + k v dt + dt² Σ_{i<k} (k − i − ½) a_i with positive weights, least at a_i = −A), so a state is
viable exactly when the braking positions stay below X. Their largest value over integers k >= 0 is at the integer
nearest the vertex v / (A dt), k* = max(0, floor(v / (A dt) + ½)):

    viable  <=>  p + max(0, k* v dt − A dt² k*² / 2) <= X.

The continuous-time set p + v|v| / (2A) <= X is smaller by up to A dt² / 8 (the vertex between samples).
"""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.optimize import linprog

from safefilters.interface import STATUS_FAILED, STATUS_FALLBACK, STATUS_PASSTHROUGH
from safefilters.mpsf import IpoptPredictiveFilter, MPSFConfig, PredictiveSafetyFilter
from safefilters.mpsf_models import ARM_MPSF_CONFIG, arm_model, double_integrator_model

A, X, DT, N = 1.0, 0.0, 0.1, 10
V_MAX = 2.0  # fuzzed start speeds |v| <= V_MAX
# braking rows: the terminal set is exact up to v_N <= (K + ½) A dt, and full braking over N periods brings any
# start with v <= (K + N + ½) A dt there, so K = 10 covers V_MAX = 2 (2.05 >= 2)
K = 10
STARTS = int(os.environ.get("MPSF_FUZZ_STARTS", 300))
INSIDE_TOL = 1e-9  # m: the interior-point answer meets its rows to about 1e-10


def viable_margin(p, v, a=A, x_max=X, dt=DT):
    """X − the largest sampled braking position (>= 0: viable), the closed form of the module docstring."""
    k = np.maximum(0.0, np.floor(v / (a * dt) + 0.5))
    return x_max - (p + np.maximum(0.0, k * v * dt - a * dt**2 * k**2 / 2))


def lp_viable(p, v, steps=80):
    """Brute force: is there a ∈ [−A, A]^steps with p_k <= X for k = 0..steps (HiGHS LP feasibility)?"""
    if p > X:
        return False
    k = np.arange(1, steps + 1)
    # p_k = p + k v dt + dt² Σ_{i<k} (k − i − ½) a_i
    w = np.where(np.arange(steps)[None, :] < k[:, None], k[:, None] - np.arange(steps)[None, :] - 0.5, 0.0)
    res = linprog(np.zeros(steps), A_ub=DT**2 * w, b_ub=X - p - k * v * DT, bounds=[(-A, A)] * steps, method="highs")
    return res.status == 0


def step(x, a):
    return np.column_stack([x[:, 0] + x[:, 1] * DT + a[:, 0] * DT**2 / 2, x[:, 1] + a[:, 0] * DT])


@pytest.fixture(scope="module")
def model():
    return double_integrator_model(A, X, DT, K)


def viable_starts(rng, n):
    """n starts in the viable set: uniform ones, and a third within 1e-3 of its boundary (some exactly on it)."""
    v = rng.uniform(-V_MAX, V_MAX, 8 * n)
    p = X - rng.uniform(0, 3, 8 * n)
    x = np.column_stack([p, v])[viable_margin(p, v) >= 0][: n - n // 3]
    vb = rng.uniform(-V_MAX, V_MAX, n // 3)
    gap = np.where(rng.random(n // 3) < 0.2, 0.0, rng.uniform(0, 1e-3, n // 3))
    edge = np.column_stack([viable_margin(0.0, vb) - gap, vb])  # p + the braking excursion = X − gap
    return np.concatenate([x, edge])


def test_closed_form_matches_braking_simulation_and_lp():
    rng = np.random.default_rng(1)
    v = rng.uniform(-V_MAX, V_MAX, 300)
    p = X - rng.uniform(-0.2, 1.5, 300)
    # the largest braking position by simulation (no formula)
    x, top = np.column_stack([p, v]), p.copy()
    for _ in range(60):
        x = step(x, np.full((len(x), 1), -A))
        top = np.maximum(top, x[:, 0])
    np.testing.assert_allclose(viable_margin(p, v), X - top, atol=1e-12)
    # viability by LP, on both sides of the boundary (states 1e-6 inside and outside it)
    boundary_p = p + viable_margin(p, v)  # on the boundary: margin 0
    for shift, want in ((-1e-6, True), (1e-6, False)):
        got = [lp_viable(bp + shift, vv) for bp, vv in zip(boundary_p[:60], v[:60])]
        assert all(g == want for g in got), (shift, got)


def test_continuous_set_is_an_inner_approximation_smaller_by_up_to_a_dt2_over_8():
    v = np.concatenate([np.linspace(0.01, V_MAX, 2001), (np.arange(20) + 0.5) * A * DT])
    sampled = X - viable_margin(np.zeros_like(v), v)  # the largest braking position from p = 0
    gap = v**2 / (2 * A) - sampled
    assert np.all(gap >= -1e-12) and np.all(gap <= A * DT**2 / 8 + 1e-12)
    np.testing.assert_allclose(gap[-20:], A * DT**2 / 8, atol=1e-12)  # vertex midway between samples


def test_edge_starts_are_on_the_boundary():
    rng = np.random.default_rng(2)
    x = viable_starts(rng, 300)
    margin = viable_margin(x[:, 0], x[:, 1])
    assert np.all(margin >= -1e-15) and np.sum(margin < 1e-3) >= 100 and np.sum(margin < 1e-15) >= 10


def test_fuzzed_viable_starts_stay_viable_and_none_is_refused(model):
    rng = np.random.default_rng(0)
    x = viable_starts(rng, STARTS)
    f = PredictiveSafetyFilter(model, MPSFConfig(horizon=N))
    refused = np.zeros(len(x), bool)
    for k in range(40):  # 2 m/s brakes to rest in 20 periods
        nominal = rng.uniform(-3 * A, 3 * A, (len(x), 1))
        a, report = f.filter(x, nominal)
        assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= A)
        bad = np.isin(report.solver_status, [STATUS_FALLBACK, STATUS_FAILED]) | report.fallback_used
        if k == 0:
            assert not bad.any(), x[bad]
        refused |= bad
        x = step(x, a)
        assert np.all(viable_margin(x[:, 0], x[:, 1]) >= -INSIDE_TOL), x[viable_margin(x[:, 0], x[:, 1]) < -1e-9]
    assert not refused.any()
    assert np.all(np.abs(x[:, 1]) <= 2 * A * DT) or np.all(x[:, 0] <= X + INSIDE_TOL)


def test_safe_nominal_passes_through_exactly(model):
    rng = np.random.default_rng(3)
    x = np.column_stack([X - rng.uniform(2.0, 3.0, 50), rng.uniform(-0.5, 0.5, 50)])
    nominal = rng.uniform(-0.5, 0.5, (50, 1))
    f = PredictiveSafetyFilter(model, MPSFConfig(horizon=N))
    a, report = f.filter(x, nominal)
    assert np.array_equal(a, nominal) and np.all(report.solver_status == STATUS_PASSTHROUGH)
    assert not report.intervened.any() and np.all(report.safety_value > 0)


def test_same_u0_as_ipopt(model):
    rng = np.random.default_rng(4)
    x = viable_starts(rng, 30)
    nominal = rng.uniform(-3, 3, (len(x), 1))
    config = MPSFConfig(horizon=N, regularization=1e-2)
    plans, solved = IpoptPredictiveFilter(model, config).solve(x, nominal)
    a, report = PredictiveSafetyFilter(model, config).filter(x, nominal)
    assert solved.all()
    np.testing.assert_allclose(a, plans[:, 0], atol=2e-5)


def test_osqp_back_end_agrees_with_the_interior_point(model):
    rng = np.random.default_rng(5)
    x = viable_starts(rng, 20)[: 20 - 20 // 3]  # away from the boundary: ADMM meets rows to its tolerance
    x[:, 0] -= 0.05
    nominal = rng.uniform(-3, 3, (len(x), 1))
    a_ipm, _ = PredictiveSafetyFilter(model, MPSFConfig(horizon=N)).filter(x, nominal)
    osqp = MPSFConfig(horizon=N, solver="osqp", max_iter=20000, feasibility_tol=1e-4)
    a_osqp, report = PredictiveSafetyFilter(model, osqp).filter(x, nominal)
    assert not report.fallback_used.any()
    np.testing.assert_allclose(a_osqp, a_ipm, atol=1e-3)


def test_failed_solve_applies_the_last_plan_then_the_emergency_action(model):
    x = np.array([[X - 0.6, 1.0], [X - 1.0, 0.5]])
    nominal = np.array([[1.0], [1.0]])
    f = PredictiveSafetyFilter(model, MPSFConfig(horizon=N))
    a0, r0 = f.filter(x, nominal)
    plan = r0.extras["plan"].copy()
    assert not r0.fallback_used.any()
    f.config = replace(f.config, max_iter=1)  # no QP converges in one iteration
    a = a0
    for k in range(1, N):
        x = step(x, a)
        a, r = f.filter(x, nominal)
        np.testing.assert_array_equal(a, plan[:, k])
        assert np.all(r.solver_status == STATUS_FALLBACK) and r.fallback_used.all()
        assert np.all(r.extras["plan_age"] == k)
    x = step(x, a)
    a, r = f.filter(x, nominal)  # the plan is used up: the documented braking action
    assert np.all(r.solver_status == STATUS_FAILED) and r.fallback_used.all()
    np.testing.assert_array_equal(a, -A * np.sign(x[:, 1:2]))
    assert np.all(np.isnan(r.safety_value))


def test_margin_is_kept_and_a_start_inside_the_margin_is_refused():
    margin = 0.1
    model = double_integrator_model(A, X, DT, K, margin)  # its braking set for the wall at X − margin
    f = PredictiveSafetyFilter(model, MPSFConfig(horizon=N, margin=margin))
    rng = np.random.default_rng(6)
    x = viable_starts(rng, 90)
    x[:, 0] -= margin  # viable for the wall at X − margin
    for _ in range(30):
        a, r = f.filter(x, np.full((len(x), 1), A))
        assert not r.fallback_used.any()
        x = step(x, a)
        assert np.all(x[:, 0] <= X - margin + INSIDE_TOL)
    g = PredictiveSafetyFilter(model, MPSFConfig(horizon=N, margin=margin))
    a, r = g.filter(np.array([[X - 0.05, 0.0]]), np.array([[A]]))  # viable, but inside the margin: no plan
    assert r.solver_status[0] == STATUS_FAILED and r.fallback_used[0] and a[0, 0] == 0.0


def test_empty_batch(model):
    a, r = PredictiveSafetyFilter(model).filter(np.zeros((0, 2)), np.zeros((0, 1)))
    assert a.shape == (0, 1) and r.solver_status.shape == (0,)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_is_refused(model, bad):
    f = PredictiveSafetyFilter(model)
    with pytest.raises(ValueError, match="state contains NaN or inf"):
        f.filter(np.array([[0.0, bad]]), np.zeros((1, 1)))
    with pytest.raises(ValueError, match="nominal action contains NaN or inf"):
        f.filter(np.zeros((1, 2)), np.array([[bad]]))


def test_huge_speeds_give_finite_in_box_actions_and_say_so(model):
    f = PredictiveSafetyFilter(model, MPSFConfig(horizon=N))
    x = np.array([[X - 1.0, 0.0], [X - 1.0, 0.0]])
    f.filter(x, np.zeros((2, 1)))  # plans exist for both
    huge = np.array([[X - 1.0, 1e200], [-1e200, -1e200]])
    a, r = f.filter(huge, np.array([[1e6], [-1e6]]))
    assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= A)
    assert np.all(r.solver_status == STATUS_FALLBACK) and r.fallback_used.all()
    g = PredictiveSafetyFilter(model, MPSFConfig(horizon=N))
    a, r = g.filter(huge, np.zeros((2, 1)))  # no plan to fall back on
    assert np.all(r.solver_status == STATUS_FAILED) and np.array_equal(a, np.array([[-A], [A]]))


def test_config_is_validated():
    for bad in (dict(horizon=0), dict(margin=np.nan), dict(solver="cvx"), dict(slack_penalty=0), dict(weights=(-1,))):
        with pytest.raises(ValueError, match="MPSFConfig"):
            MPSFConfig(**bad)


def test_linear_model_is_detected(model):
    assert PredictiveSafetyFilter(model).rows.linear


def test_arm_clearance_matches_the_scene_geometry():
    from slide.scene import Scene

    scene = Scene()
    c = scene.config
    m = arm_model(c.robot, c.human, c.dt)
    x = scene.sample_initial_states(64, torch.Generator().manual_seed(7)).numpy()
    x[:, [2, 3, 6, 7]] = np.random.default_rng(7).uniform(-1, 1, (64, 4))
    got = np.array([np.asarray(m.barrier(xi[:4], xi[4:], 0.0)).ravel() for xi in x])
    want = scene.link_pair_distances(torch.as_tensor(x)).distance.flatten(1).numpy()
    want = want - c.robot.link_radius - c.human.link_radius
    np.testing.assert_allclose(got, want, atol=1e-6)
    t = 0.3  # the obstacle extrapolated at its measured joint velocity
    later = x.copy()
    later[:, 4:6] += t * x[:, 6:8]
    got = np.array([np.asarray(m.barrier(xi[:4], xi[4:], t)).ravel() for xi in x])
    want = scene.link_pair_distances(torch.as_tensor(later)).distance.flatten(1).numpy()
    np.testing.assert_allclose(got, want - c.robot.link_radius - c.human.link_radius, atol=1e-6)


def test_arm_filter_actions_are_finite_and_in_the_box():
    from slide.nominal import NominalController
    from slide.scene import Scene

    scene = Scene()
    c = scene.config
    f = PredictiveSafetyFilter(arm_model(c.robot, c.human, c.dt), ARM_MPSF_CONFIG)
    assert not f.rows.linear
    x = scene.sample_initial_states(16, torch.Generator().manual_seed(8)).numpy()
    nominal = NominalController(scene)(x) * 5  # also outside the box
    for _ in range(3):
        a, r = f.filter(x, nominal)
        assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= np.asarray(c.robot.torque_limit))
        x = scene.step(torch.as_tensor(x), torch.as_tensor(a), torch.zeros(16, 2)).numpy()


def test_interior_point_matches_cvxpy_on_random_qps():
    cp = pytest.importorskip("cvxpy")
    from safefilters.mpsf_ipm import solve_qps

    rng = np.random.default_rng(9)
    batch, n, rows = 20, 6, 9
    p_diag = rng.uniform(0.1, 2.0, n)
    q = rng.normal(size=(batch, n))
    g = rng.normal(size=(batch, rows, n))
    z0 = rng.uniform(-0.5, 0.5, (batch, n))  # strictly inside every row and the box: every QP is feasible
    b = np.einsum("brn,bn->br", g, z0) - rng.exponential(0.3, (batch, rows))
    b[:, -1] = -np.inf  # an inactive row
    low, high = -np.ones(n), np.ones(n)
    z, converged, _ = solve_qps(p_diag, q, g, b, low, high)
    assert converged.all()
    for i in range(batch):
        v = cp.Variable(n)
        cost = 0.5 * cp.sum(cp.multiply(p_diag, cp.square(v))) + q[i] @ v
        cp.Problem(cp.Minimize(cost), [g[i, :-1] @ v >= b[i, :-1], v >= low, v <= high]).solve()
        np.testing.assert_allclose(z[i], v.value, atol=1e-5)
        assert np.all(g[i, :-1] @ z[i] - b[i, :-1] >= -1e-9)


def test_a_singular_normal_matrix_fails_only_its_item():
    from safefilters.mpsf_ipm import _solve

    m = np.stack([np.eye(3) * 2.0, np.zeros((3, 3)), np.diag([1.0, 2.0, 4.0]), np.full((3, 3), np.nan)])
    x, ok = _solve(m, np.ones((4, 3)))
    assert ok.tolist() == [True, False, True, False]
    np.testing.assert_allclose(x, [[0.5] * 3, [0.0] * 3, [1.0, 0.5, 0.25], [0.0] * 3])
