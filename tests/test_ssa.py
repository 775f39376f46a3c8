"""The SSA filter: safety index and Lie derivatives, the OSQP QP (vs cvxpy), fallbacks, the interface."""
from __future__ import annotations

import ast
import inspect

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import safefilters.ssa as ssa_module
from safefilters.arm import TORCH_OPS, TorchArm, inverse_dynamics
from safefilters.interface import (STATUS_FAILED, STATUS_PASSTHROUGH, STATUS_RELAXED, STATUS_SOLVED, Filtered,
                                   FilterReport, SafetyFilter, chain, clip_to_box)
from safefilters.ssa import (CapsulePairIndex, SSAConfig, SSAFilter, SSAQP, feasible_2d, ssa_cvxpy_problem)
from slide.config import SceneConfig
from slide.scene import Scene

CFG = SceneConfig()
ROBOT, HUMAN = CFG.robot, CFG.human
LOW, HIGH = ROBOT.torque_low, ROBOT.torque_high
_FILTERS: dict = {}


def ssa(**kw) -> SSAFilter:
    """Filters cached per config (their OSQP problems are set up once per batch size)."""
    key = tuple(sorted(kw.items()))
    if key not in _FILTERS:
        _FILTERS[key] = SSAFilter(ROBOT, HUMAN, SSAConfig(**kw))
    return _FILTERS[key]


def random_states(n: int, seed: int, speed: float = 2.0) -> np.ndarray:
    """Random joint states of both arms, near each other often enough (any angles, random speeds)."""
    rng = np.random.default_rng(seed)
    x = np.empty((n, 8))
    x[:, [0, 4]] = rng.uniform(0.0, np.pi, (n, 2))
    x[:, [1, 5]] = rng.uniform(-2.6, 2.6, (n, 2))
    x[:, [2, 3, 6, 7]] = rng.normal(0, speed, (n, 4))
    return x


def near_states(n: int, seed: int) -> np.ndarray:
    """Random states with the arms close (capsule clearance below 0.15 m), so constraints are active."""
    scene, out, s = Scene(), [], seed
    while sum(len(o) for o in out) < n:
        x = random_states(4 * n, s)
        d = scene.min_capsule_distance(torch.as_tensor(x)).numpy()
        out.append(x[(d > 0.005) & (d < 0.15)])
        s += 1000
    return np.concatenate(out)[:n]


# --- the safety index and its Lie derivatives ---------------------------------------------------


def test_index_distance_matches_scene_pair_order():
    x = random_states(64, 0)
    terms = ssa().index.evaluate(x[:, :4], x[:, 4:])
    ref = Scene().link_pair_distances(torch.as_tensor(x)).distance.reshape(64, 4).numpy()
    np.testing.assert_allclose(terms.distance, ref, atol=1e-12)
    cfg = ssa().config
    big_d = cfg.d_min + ROBOT.link_radius + HUMAN.link_radius
    np.testing.assert_allclose(terms.phi, big_d**2 - terms.distance**2 - cfg.k * terms.distance_dot, atol=1e-12)


def _coast_torque(arm, x: torch.Tensor) -> torch.Tensor:
    """Torque giving zero joint acceleration (the index's model of the obstacle)."""
    z = torch.zeros_like(x[:, 0])
    return torch.stack(inverse_dynamics(arm, x[:, 1], x[:, 2], x[:, 3], z, z, TORCH_OPS), -1)


def _rollout(x: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Both arms simulated for dt (negative: backwards) with the scene's RK4; obstacle coasting.

    The index models the rigid-body arm: the drives' joint speed limit (which these random
    speeds exceed) is not part of φ̇, so it is left out of the reference too."""
    from dataclasses import replace

    xt, ut = torch.as_tensor(x), torch.as_tensor(u)
    xr = TorchArm(replace(ROBOT, max_joint_speed=None)).step(xt[:, :4], ut, dt, 4)
    human = replace(HUMAN, max_joint_speed=None)
    xo = TorchArm(human).step(xt[:, 4:], _coast_torque(human, xt[:, 4:]), dt, 4)
    return xr.numpy(), xo.numpy()


def test_phi_dot_matches_finite_difference_along_simulated_dynamics():
    """φ̇ = L_f φ + L_g φ u against a central difference of φ along the simulated closed loop."""
    x = np.concatenate([random_states(150, 1), near_states(150, 2)])
    u = np.random.default_rng(3).uniform(LOW, HIGH, (x.shape[0], 2))
    index = CapsulePairIndex(ROBOT, HUMAN, d_min=0.05, k=0.1)
    terms = index.evaluate(x[:, :4], x[:, 4:])
    h = 1e-5
    phi_p = index.evaluate(*_rollout(x, u, h)).phi
    phi_m = index.evaluate(*_rollout(x, u, -h)).phi
    fd = (phi_p - phi_m) / (2 * h)
    ok = terms.distance > 1e-3  # away from touching centre lines (normal undefined)
    err = np.abs(fd - terms.phi_dot(u))[ok]
    assert err.max() < 1e-4 * (1 + np.abs(fd[ok]).max()), err.max()
    # the interior-witness terms matter: holding s, t fixed is visibly worse on the same states
    fixed = CapsulePairIndex(ROBOT, HUMAN, d_min=0.05, k=0.1, witness_motion=False).evaluate(x[:, :4], x[:, 4:])
    assert np.abs(fd - fixed.phi_dot(u))[ok].max() > 100 * err.max()


def test_fixed_witness_phi_dot_matches_finite_difference_of_fixed_witness_index():
    """witness_motion=False is the exact derivative of φ with the witness parameters frozen."""
    x = near_states(100, 4)
    u = np.random.default_rng(5).uniform(LOW, HIGH, (x.shape[0], 2))
    k = 0.1
    index = CapsulePairIndex(ROBOT, HUMAN, d_min=0.05, k=k, witness_motion=False)
    terms = index.evaluate(x[:, :4], x[:, 4:])

    def frozen_distance(xr, xo):
        (b, e, p), (bo, eo, po) = (TorchArm(ROBOT).points(torch.as_tensor(xr)),
                                   TorchArm(HUMAN).points(torch.as_tensor(xo)))
        out = []
        for i, (a0, a1) in enumerate(((b, e), (e, p))):
            for j, (c0, c1) in enumerate(((bo, eo), (eo, po))):
                s = torch.as_tensor(terms.s[:, 2 * i + j])[:, None]
                t = torch.as_tensor(terms.t[:, 2 * i + j])[:, None]
                out.append((a0 + s * (a1 - a0) - c0 - t * (c1 - c0)).norm(dim=-1))
        return torch.stack(out, -1).numpy()

    h = 1e-4
    d0 = frozen_distance(x[:, :4], x[:, 4:])
    dp, dm = frozen_distance(*_rollout(x, u, h)), frozen_distance(*_rollout(x, u, -h))
    d1, d2 = (dp - dm) / (2 * h), (dp - 2 * d0 + dm) / h**2
    np.testing.assert_allclose(d1, terms.distance_dot, atol=2e-5)  # O(h²) central difference
    fd = -2 * d0 * d1 - k * d2
    assert np.abs(fd - terms.phi_dot(u)).max() < 1e-4 * (1 + np.abs(fd).max())


# --- the QP: exact feasibility, OSQP against cvxpy -----------------------------------------------


def random_qps(n: int, seed: int):
    rng = np.random.default_rng(seed)
    g = rng.normal(0, 0.5, (n, 4, 2)) * rng.uniform(0, 1, (n, 4, 1)) ** 2
    h = rng.normal(0, 4.0, (n, 4))
    active = rng.uniform(size=(n, 4)) < 0.6
    nominal = rng.uniform(-30, 30, (n, 2))
    return g, h, active, nominal


def test_feasibility_check_matches_linear_programming():
    from scipy.optimize import linprog

    g, h, active, _ = random_qps(300, 6)
    feas = feasible_2d(g, h, active, LOW, HIGH)
    for i in range(300):
        rows = np.flatnonzero(active[i])
        res = linprog(np.zeros(2), A_ub=g[i, rows] if rows.size else None, b_ub=h[i, rows] if rows.size else None,
                      bounds=list(zip(LOW, HIGH)), method="highs")
        assert feas[i] == (res.status == 0), i
    assert 0.2 < feas.mean() < 0.95  # both kinds are exercised


@pytest.mark.parametrize("layout", ["block", "per_item"])
def test_osqp_agrees_with_cvxpy_on_random_problems(layout):
    import cvxpy as cp

    cfg = SSAConfig(layout=layout, weights=((2.0, 0.5), (0.5, 1.0)))
    qp = SSAQP(LOW, HIGH, cfg)
    g, h, active, nominal = random_qps(120, 7)
    action, info = qp.solve(g, h, active, nominal)
    status = info["status"]
    assert set(status) <= {STATUS_PASSTHROUGH, STATUS_SOLVED, STATUS_RELAXED}
    assert (status == STATUS_SOLVED).sum() > 20 and (status == STATUS_RELAXED).sum() > 10
    for i in range(len(status)):
        if not active[i].any():  # no constraint: passthrough is the box clip by definition
            np.testing.assert_array_equal(action[i], np.clip(nominal[i], LOW, HIGH))
            continue
        prob = ssa_cvxpy_problem(g[i], h[i], active[i], nominal[i], LOW, HIGH, cfg.weights,
                                 relaxed=status[i] == STATUS_RELAXED, slack_weight=cfg.slack_weight)
        u = prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        assert prob.problem.status == cp.OPTIMAL
        np.testing.assert_allclose(action[i], u, atol=1e-5, err_msg=f"item {i} ({status[i]})")


def test_filter_cvxpy_problem_agrees_and_takes_user_constraints():
    import cvxpy as cp

    f = ssa(d_min=0.3)
    x = near_states(40, 8)
    nominal = np.random.default_rng(9).uniform(-25, 25, (40, 2))
    action, rep = f.filter(x, nominal)
    solved = np.flatnonzero(np.isin(rep.solver_status, [STATUS_SOLVED, STATUS_RELAXED]))
    assert solved.size > 5
    for i in solved:
        u = f.cvxpy_problem(x[i], nominal[i]).solve(solver=cp.CLARABEL)
        np.testing.assert_allclose(action[i], u, atol=1e-5)
    # a user constraint on top of the same QP
    i = solved[0]
    prob = f.cvxpy_problem(x[i], nominal[i], relaxed=True, extra_constraints=lambda u: [cp.abs(u) <= 5.0])
    assert np.all(np.abs(prob.solve(solver=cp.CLARABEL)) <= 5.0 + 1e-6)


def test_block_and_per_item_layouts_agree():
    x = near_states(80, 10)
    nominal = np.random.default_rng(11).uniform(-25, 25, (80, 2))
    a1, r1 = ssa(d_min=0.3, layout="block").filter(x, nominal)
    a2, r2 = ssa(d_min=0.3, layout="per_item").filter(x, nominal)
    np.testing.assert_allclose(a1, a2, atol=1e-7)
    assert (r1.solver_status == r2.solver_status).all()


# --- property tests ------------------------------------------------------------------------------

B = 6
state_batches = arrays(np.float64, (B, 8), elements=st.floats(-3.5, 3.5, allow_nan=False, width=64))
nominal_batches = arrays(np.float64, (B, 2), elements=st.floats(-40, 40, allow_nan=False, width=64))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(x=state_batches, nominal=nominal_batches, d_min=st.sampled_from([0.05, 0.3, 0.6]),
       layout=st.sampled_from(["block", "per_item"]))
def test_property_action_finite_in_box_passthrough_and_constraint(x, nominal, d_min, layout):
    f = ssa(d_min=d_min, layout=layout)
    action, rep = f.filter(x, nominal)
    assert action.shape == (B, 2) and np.all(np.isfinite(action))
    assert np.all(action >= LOW - 1e-9) and np.all(action <= HIGH + 1e-9)
    phi = rep.extras["phi"]
    np.testing.assert_allclose(rep.safety_value, phi.max(1))
    # every φ < 0: the nominal action, exactly (clipped into the box if it was outside)
    safe = (phi < 0).all(1)
    np.testing.assert_array_equal(action[safe], clip_to_box(nominal[safe], LOW, HIGH))
    assert (rep.solver_status[safe] == STATUS_PASSTHROUGH).all()
    # a feasible QP: its constraints hold to 1e-6 for the returned action
    _, g, h, active = f.constraints(x)
    feasible = feasible_2d(g, h, active, LOW, HIGH)
    assert np.isin(rep.solver_status[feasible], [STATUS_PASSTHROUGH, STATUS_SOLVED]).all()
    resid = np.where(active, np.einsum("bpm,bm->bp", g, action) - h, -np.inf)
    assert np.all(resid[feasible] <= 1e-6)
    # infeasible items say so
    infeasible = ~feasible & active.any(1)
    assert rep.fallback_used[infeasible].all() and (rep.solver_status[infeasible] == STATUS_RELAXED).all()
    assert np.all(rep.intervened == np.any(action != nominal, axis=1))


# --- passthrough, infeasible, emergency ------------------------------------------------------------


def far_state() -> np.ndarray:
    """Both arms stretched along their own table edge, at rest, 0.5 m apart: every φ < 0."""
    return np.array([[0.3, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0]])


def test_passthrough_when_every_phi_negative():
    f = ssa()
    nominal = np.array([[3.25, -7.5]])
    action, rep = f.filter(far_state(), nominal)
    assert (rep.extras["phi"] < 0).all()
    assert action is not nominal and np.array_equal(action, nominal)
    assert rep.solver_status[0] == STATUS_PASSTHROUGH and not rep.intervened[0] and not rep.fallback_used[0]


def approaching_state() -> np.ndarray:
    """Both end effectors moving fast toward each other, 5 cm of clearance."""
    scene = Scene()
    x = near_states(400, 12)
    terms = ssa().index.evaluate(x[:, :4], x[:, 4:])
    i = int(np.argmin(terms.distance_dot.min(1)))
    assert scene.min_capsule_distance(torch.as_tensor(x[i:i + 1])).item() > 0
    return x[i:i + 1]


def test_infeasible_qp_is_relaxed_and_reported():
    f = ssa()
    x = approaching_state()  # so fast that even φ̇ <= 0 would need more than the 20 N·m of the box
    nominal = np.zeros((1, 2))
    _, g, h, active = f.constraints(x)
    assert not feasible_2d(g, h, active, LOW, HIGH)[0]
    action, rep = f.filter(x, nominal)
    assert rep.solver_status[0] == STATUS_RELAXED and rep.fallback_used[0]
    assert rep.extras["violation"][0] > 0 and rep.intervened[0]
    assert np.all(np.abs(action) <= HIGH)
    # the relaxed answer is the slack QP's, and it decreases φ faster than the nominal action would
    import cvxpy as cp

    u = f.cvxpy_problem(x[0], nominal[0]).solve(solver=cp.CLARABEL)
    np.testing.assert_allclose(action[0], u, atol=1e-5)
    terms = f.index.evaluate(x[:, :4], x[:, 4:])
    act = rep.extras["active"][0]
    assert terms.phi_dot(action)[0][act].max() < terms.phi_dot(nominal)[0][act].max()


def test_solver_failure_uses_documented_emergency_action(monkeypatch):
    f = SSAFilter(ROBOT, HUMAN, SSAConfig())
    x = approaching_state()
    nominal = np.array([[1.0, -1.0]])
    qp = f.qp.problem(1)

    def broken(use, g, h, active, relaxed, u_nom):
        n = use.size
        return np.full((n, 2), np.nan), np.full((n, 4), np.nan), np.full(n, 7), np.zeros(n, int)

    monkeypatch.setattr(qp, "solve", broken)
    action, rep = f.filter(x, nominal)
    assert rep.solver_status[0] == STATUS_FAILED and rep.fallback_used[0] and rep.intervened[0]
    terms = f.index.evaluate(x[:, :4], x[:, 4:])
    k = terms.phi[0].argmax()
    np.testing.assert_array_equal(action[0], np.where(terms.lg[0, k] > 0, LOW, HIGH))


# --- the interface: wrapping, chaining, set-up once, bad input ------------------------------------


class HalveFilter:
    """A user filter: halves the action, reports every item as intervened."""

    def filter(self, state, nominal):
        n = nominal.shape[0]
        return 0.5 * nominal, FilterReport(np.ones(n, bool), np.zeros(n), np.full(n, STATUS_SOLVED, dtype=object),
                                           np.zeros(n, bool))


def test_plugs_into_interface_wraps_controllers_and_chains():
    f = ssa()
    assert isinstance(f, SafetyFilter)
    x = np.concatenate([far_state(), approaching_state()])
    user = lambda s: np.tile([[15.0, -12.0]], (s.shape[0], 1))  # noqa: E731
    wrapped = Filtered(user, f)
    a = wrapped(x)
    assert wrapped.last_report.solver_status[0] == STATUS_PASSTHROUGH
    np.testing.assert_array_equal(a[0], [15.0, -12.0])
    # chained both ways: each stage sees the previous one's output as its nominal action
    a1, r1 = chain(f, HalveFilter()).filter(x, user(x))
    np.testing.assert_allclose(a1, 0.5 * a)
    assert len(r1.stages) == 2 and r1.intervened.all()
    a2, r2 = chain(HalveFilter(), f).filter(x, user(x))
    np.testing.assert_array_equal(a2, f.filter(x, 0.5 * user(x))[0])
    np.testing.assert_array_equal(r2.safety_value, r2.stages[1].safety_value)
    wrapped.reset(2)  # resets the filter's problems too


@pytest.mark.parametrize("layout", ["block", "per_item"])
def test_problem_is_set_up_once_then_updated(monkeypatch, layout):
    import osqp

    calls = []
    real = osqp.OSQP.setup
    monkeypatch.setattr(osqp.OSQP, "setup", lambda self, *a, **k: calls.append(1) or real(self, *a, **k))
    f = SSAFilter(ROBOT, HUMAN, SSAConfig(d_min=0.3, layout=layout))
    x = near_states(30, 13)
    f.filter(x, np.full((30, 2), 5.0))
    first = len(calls)
    assert first == 1 if layout == "block" else 1 <= first <= 30  # per item: one problem per item, on first use
    for k in range(3):
        _, rep = f.filter(x, np.full((30, 2), -5.0 * k))
        assert (rep.solver_status != STATUS_PASSTHROUGH).any()
    assert len(calls) <= (1 if layout == "block" else 30) and f.qp.problem(30) is f.qp.problem(30)


def test_clear_errors_for_bad_input():
    f = ssa()
    x, u = near_states(3, 14), np.zeros((3, 2))
    with pytest.raises(ValueError, match="state must have shape"):
        f.filter(x[0], u)
    with pytest.raises(ValueError, match="at least 8 columns"):
        f.filter(x[:, :7], u)
    with pytest.raises(ValueError, match=r"nominal must have shape \(B, 2\)"):
        f.filter(x, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="batch sizes differ"):
        f.filter(x, np.zeros((2, 2)))
    bad = x.copy()
    bad[1, 6] = np.nan
    with pytest.raises(ValueError, match=r"state contains NaN or inf in rows \[1\]"):
        f.filter(bad, u)
    with pytest.raises(ValueError, match="nominal contains NaN"):
        f.filter(x, np.array([[0.0, 0.0], [np.inf, 0.0], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="d_min, k, eta"):
        SSAConfig(k=-1.0)
    with pytest.raises(ValueError, match="positive definite"):
        SSAConfig(weights=((1.0, 2.0), (2.0, 1.0)))
    with pytest.raises(ValueError, match="layout"):
        SSAConfig(layout="dense")


def test_generic_modules_import_neither_slide_nor_comparisons():
    """Every module of the safefilters package, not only ssa.py (the SSA is split over several)."""
    from pathlib import Path

    files = sorted(Path(inspect.getsourcefile(ssa_module)).parent.glob("*.py"))
    assert {"ssa.py", "ssa_index.py", "qp.py", "qp_osqp.py", "ssa_cvxpy.py"} <= {f.name for f in files}
    for f in files:
        tree = ast.parse(f.read_text())
        names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.level == 0]
        assert not [m for m in names if m.split(".")[0] in ("slide", "comparisons")], f.name


def test_ssa_registered_as_filtered_nominal():
    from comparisons.methods import build
    from slide.nominal import NominalController

    m = build("ssa", Scene())
    assert isinstance(m, Filtered) and isinstance(m.nominal, NominalController)
    assert isinstance(m.safety_filter, SSAFilter) and m.safety_filter.obstacle_columns == [4, 5, 6, 7]


def test_closed_loop_ssa_collides_less_than_nosafety_on_paired_trials(scene):
    from comparisons.evaluate import Trials, run_closed_loop
    from comparisons.methods import build

    trials = Trials.sample(scene, 200, 5)
    base = run_closed_loop(scene, build("nosafety", scene), "influenceable", trials, progress=False)
    safe = run_closed_loop(scene, build("ssa", scene), "influenceable", trials, progress=False)
    assert safe.collision.sum() < 0.5 * base.collision.sum()
    assert 0 < safe.interventions.sum() < safe.end_step.sum()
