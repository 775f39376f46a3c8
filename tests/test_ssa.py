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
from safefilters.arm import inverse_dynamics
from safefilters.arm_torch import TORCH_OPS, TorchArm
from safefilters.interface import (
    STATUS_CLIPPED,
    STATUS_FAILED,
    STATUS_PASSTHROUGH,
    STATUS_RELAXED,
    STATUS_SOLVED,
    Filtered,
    FilterReport,
    SafetyFilter,
    chain,
    clip_to_box,
)
from safefilters.ssa import (
    SSAQP,
    CapsulePairIndex,
    SSAConfig,
    SSAFilter,
    feasible_2d,
    normalize_rows,
    ssa_cvxpy_problem,
)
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
        (b, e, p), (bo, eo, po) = (
            TorchArm(ROBOT).points(torch.as_tensor(xr)),
            TorchArm(HUMAN).points(torch.as_tensor(xo)),
        )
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
        res = linprog(
            np.zeros(2),
            A_ub=g[i, rows] if rows.size else None,
            b_ub=h[i, rows] if rows.size else None,
            bounds=list(zip(LOW, HIGH)),
            method="highs",
        )
        assert feas[i] == (res.status == 0), i
    assert 0.2 < feas.mean() < 0.95  # both kinds are exercised


SOLVERS = [dict(solver="exact"), dict(solver="osqp", layout="block"), dict(solver="osqp", layout="per_item")]
CLARABEL_TIGHT = dict(tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)


@pytest.mark.parametrize("kw", SOLVERS, ids=lambda kw: "-".join(kw.values()))
def test_qp_agrees_with_cvxpy_on_random_problems(kw):
    """Hard answers and lexicographic relaxations against the cvxpy twin solved by CLARABEL."""
    import cvxpy as cp

    cfg = SSAConfig(weights=((2.0, 0.5), (0.5, 1.0)), **kw)
    qp = SSAQP(LOW, HIGH, cfg)
    g, h, active, nominal = random_qps(120, 7)
    action, info = qp.solve(g, h, active, nominal)
    status = info["status"]
    failed = status == STATUS_FAILED  # OSQP only: it did not converge (max_iter), reported, never silent
    assert failed.sum() == 0 if kw["solver"] == "exact" else failed.mean() < 0.05
    assert info["fallback"][failed].all()
    assert set(status) <= {STATUS_PASSTHROUGH, STATUS_CLIPPED, STATUS_SOLVED, STATUS_RELAXED, STATUS_FAILED}
    assert (status == STATUS_SOLVED).sum() > 20 and (status == STATUS_RELAXED).sum() > 10
    relax = active.any(1) & ~qp.feasible(g, h, active)
    np.testing.assert_array_equal((status == STATUS_RELAXED)[~failed], relax[~failed])
    for i in np.flatnonzero(~failed):
        if not active[i].any():  # no constraint: passthrough is the box clip by definition
            np.testing.assert_array_equal(action[i], np.clip(nominal[i], LOW, HIGH))
            continue
        prob = ssa_cvxpy_problem(
            g[i], h[i], active[i], nominal[i], (LOW, HIGH), cfg.weights, relaxed=status[i] == STATUS_RELAXED
        )
        u = prob.solve(solver=cp.CLARABEL, **CLARABEL_TIGHT)
        assert prob.problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
        if status[i] == STATUS_RELAXED:  # least worst violation first: ours is no worse than the LP's optimum
            vstar = prob.first_stage.value
            gn, hn, us, _ = normalize_rows(g[i : i + 1], h[i : i + 1], active[i : i + 1], LOW, HIGH)
            vtol = 1e-9 if kw["solver"] == "exact" else cfg.constraint_tol  # OSQP meets rows to its tolerance
            assert (gn[0, us[0]] @ action[i] - hn[0, us[0]]).max() <= vstar + vtol * (1 + abs(vstar))
            tol = 1e-5 * (1 + abs(vstar))  # the twin's second stage has LEVEL_MARGIN of room, relative to v*
        else:
            tol = 1e-6 if kw["solver"] == "exact" else 1e-5
        np.testing.assert_allclose(action[i], u, atol=tol, err_msg=f"item {i} ({status[i]})")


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


def test_exact_and_osqp_layouts_agree():
    x = near_states(80, 10)
    nominal = np.random.default_rng(11).uniform(-25, 25, (80, 2))
    a0, r0 = ssa(d_min=0.3).filter(x, nominal)
    a1, r1 = ssa(d_min=0.3, solver="osqp", layout="block").filter(x, nominal)
    a2, r2 = ssa(d_min=0.3, solver="osqp", layout="per_item").filter(x, nominal)
    ok = (r1.solver_status != STATUS_FAILED) & (r2.solver_status != STATUS_FAILED)
    assert ok.mean() > 0.9
    hard = ok & (r0.solver_status != STATUS_RELAXED)
    np.testing.assert_allclose(a1[hard], a0[hard], atol=1e-5)
    np.testing.assert_allclose(a2[hard], a0[hard], atol=1e-5)
    soft = ok & ~hard  # OSQP's relaxed rows get a little room (constraint_tol 1e-3), so answers move a little
    np.testing.assert_allclose(a1[soft], a0[soft], atol=1e-3)
    np.testing.assert_allclose(a2[soft], a0[soft], atol=1e-3)
    assert (r1.solver_status[ok] == r0.solver_status[ok]).all() and (r2.solver_status[ok] == r0.solver_status[ok]).all()


# --- property tests ------------------------------------------------------------------------------

B = 6
state_batches = arrays(np.float64, (B, 8), elements=st.floats(-3.5, 3.5, allow_nan=False, width=64))
nominal_batches = arrays(np.float64, (B, 2), elements=st.floats(-40, 40, allow_nan=False, width=64))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    x=state_batches,
    nominal=nominal_batches,
    d_min=st.sampled_from([0.05, 0.3, 0.6]),
    solver=st.sampled_from(["exact", "osqp"]),
)
def test_property_action_finite_in_box_passthrough_and_constraint(x, nominal, d_min, solver):
    f = ssa(d_min=d_min, solver=solver)
    action, rep = f.filter(x, nominal)
    assert action.shape == (B, 2) and np.all(np.isfinite(action))
    assert np.all(action >= LOW - 1e-9) and np.all(action <= HIGH + 1e-9)
    phi = rep.extras["phi"]
    np.testing.assert_allclose(rep.safety_value, phi.max(1))
    # every φ < 0: the nominal action, exactly (clipped into the box if it was outside)
    safe = (phi < 0).all(1)
    np.testing.assert_array_equal(action[safe], clip_to_box(nominal[safe], LOW, HIGH))
    outside = np.any((nominal < LOW) | (nominal > HIGH), axis=1)
    assert (rep.solver_status[safe & ~outside] == STATUS_PASSTHROUGH).all()
    assert (rep.solver_status[safe & outside] == STATUS_CLIPPED).all() and rep.intervened[safe & outside].all()
    # a feasible QP: its constraints hold to 1e-6 for the returned action
    _, g, h, active = f.constraints(x)
    feasible = feasible_2d(g, h, active, LOW, HIGH)
    allowed = [STATUS_PASSTHROUGH, STATUS_CLIPPED, STATUS_SOLVED] + ([STATUS_FAILED] if solver == "osqp" else [])
    assert np.isin(rep.solver_status[feasible], allowed).all()
    ok = feasible & (rep.solver_status != STATUS_FAILED)
    resid = np.where(active, np.einsum("bpm,bm->bp", g, action) - h, -np.inf)
    assert np.all(resid[ok] <= 1e-6)
    assert rep.fallback_used[rep.solver_status == STATUS_FAILED].all()
    # infeasible items say so
    infeasible = ~feasible & active.any(1)
    assert rep.fallback_used[infeasible].all()
    assert np.isin(rep.solver_status[infeasible], [STATUS_RELAXED, STATUS_FAILED]).all()
    assert (rep.solver_status[~infeasible] != STATUS_RELAXED).all()
    assert np.all(rep.intervened == (np.any(action != nominal, axis=1) | rep.fallback_used))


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
    assert scene.min_capsule_distance(torch.as_tensor(x[i : i + 1])).item() > 0
    return x[i : i + 1]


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
    # the relaxed answer is the lexicographic one, and it decreases φ faster than the nominal action would
    import cvxpy as cp

    u = f.cvxpy_problem(x[0], nominal[0]).solve(solver=cp.CLARABEL, **CLARABEL_TIGHT)
    np.testing.assert_allclose(action[0], u, atol=1e-6)
    terms = f.index.evaluate(x[:, :4], x[:, 4:])
    act = rep.extras["active"][0]
    assert terms.phi_dot(action)[0][act].max() < terms.phi_dot(nominal)[0][act].max()


def test_solver_failure_uses_documented_emergency_action(monkeypatch):
    f = SSAFilter(ROBOT, HUMAN, SSAConfig(solver="osqp"))
    x, nominal = THIN_STRIP_STATE, THIN_STRIP_NOMINAL  # a feasible QP, so OSQP is asked (defined below)
    assert f.qp.feasible(*f.constraints(x)[1:])[0]
    qp = f.qp.problem(1)

    def broken(use, g, h, active, u_nom):
        n = use.size
        return np.full((n, 2), np.nan), np.full(n, 7), np.zeros(n, int)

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
        return 0.5 * nominal, FilterReport(
            np.ones(n, bool), np.zeros(n), np.full(n, STATUS_SOLVED, dtype=object), np.zeros(n, bool)
        )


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
    # the merged value is the most severe stage's, ties to the first: SSA's only where it did more than solve
    ssa_worse = np.isin(r2.stages[1].solver_status, ["relaxed", "fallback", "failed"])
    want = np.where(ssa_worse, r2.stages[1].safety_value, r2.stages[0].safety_value)
    np.testing.assert_array_equal(r2.safety_value, want)
    wrapped.reset(2)  # resets the filter's problems too


@pytest.mark.parametrize("layout", ["block", "per_item"])
def test_osqp_problem_is_set_up_once_then_updated(monkeypatch, layout):
    import osqp

    calls = []
    real = osqp.OSQP.setup
    monkeypatch.setattr(osqp.OSQP, "setup", lambda self, *a, **k: calls.append(1) or real(self, *a, **k))
    f = SSAFilter(ROBOT, HUMAN, SSAConfig(d_min=0.3, solver="osqp", layout=layout))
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
    with pytest.raises(ValueError, match="k must be a finite number >= 0"):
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


# --- exactness of the QP on filter states (issue 32b) --------------------------------------------

THIN_STRIP_STATE = np.array(
    [[2.58293949, -0.22907312, -1.47670573, -1.32224135, 1.4408458, -1.10907183, -0.70428366, -2.47297672]]
)
THIN_STRIP_NOMINAL = np.array([[16.14985794, 11.23125059]])


def test_thin_strip_regression_state_is_solved_exactly():
    """OSQP hit max_iter here and the quadratic-slack relaxation returned [16.08, 20] as `relaxed`."""
    import cvxpy as cp

    f = SSAFilter(ROBOT, HUMAN, SSAConfig())
    action, rep = f.filter(THIN_STRIP_STATE, THIN_STRIP_NOMINAL)
    ref = f.cvxpy_problem(THIN_STRIP_STATE[0], THIN_STRIP_NOMINAL[0], relaxed=False).solve(
        solver=cp.CLARABEL, **CLARABEL_TIGHT
    )
    assert rep.solver_status[0] == STATUS_SOLVED and not rep.fallback_used[0] and rep.intervened[0]
    np.testing.assert_allclose(action[0], ref, atol=1e-6)
    np.testing.assert_allclose(action[0], [4.145, 20.0], atol=1e-3)  # the figure
    # the OSQP back end does not converge here: it says so and takes the emergency action
    _, rep_osqp = SSAFilter(ROBOT, HUMAN, SSAConfig(solver="osqp")).filter(THIN_STRIP_STATE, THIN_STRIP_NOMINAL)
    assert rep_osqp.solver_status[0] in (STATUS_SOLVED, STATUS_FAILED) and rep_osqp.solver_status[0] != STATUS_RELAXED


def binding_states(n: int, seed: int, d_min: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """n states near contact with nominal torques the filter cannot pass through (the QP binds)."""
    f, xs, us, s = ssa(d_min=d_min), [], [], seed
    while sum(len(x) for x in xs) < n:
        x = near_states(4 * n, s)
        u = np.random.default_rng(s + 1).uniform(-30, 30, (len(x), 2))
        _, rep = f.filter(x, u)
        keep = ~np.isin(rep.solver_status, [STATUS_PASSTHROUGH, STATUS_CLIPPED])
        xs.append(x[keep]), us.append(u[keep])
        s += 7919
    return np.concatenate(xs)[:n], np.concatenate(us)[:n]


def compare_with_cvxpy(x: np.ndarray, u: np.ndarray, d_min: float = 0.05) -> dict:
    """The filter against its cvxpy twin solved by CLARABEL (SCS where CLARABEL neither solves nor
    proves infeasibility), item by item; feasibility decided by that solver on the hard QP
    (independent of the filter's own check)."""
    import cvxpy as cp

    f = ssa(d_min=d_min)
    action, rep = f.filter(x, u)
    out = {
        "n": len(x),
        "feasible": 0,
        "max_err_feasible": 0.0,
        "not_solved_where_feasible": 0,
        "relaxed_where_feasible": 0,
        "infeasible": 0,
        "relaxed_where_infeasible": 0,
        "undecided": 0,
    }
    for i in range(len(x)):
        hard = f.cvxpy_problem(x[i], u[i], relaxed=False)
        ref = hard.solve(solver=cp.CLARABEL, **CLARABEL_TIGHT)
        if hard.problem.status not in (cp.OPTIMAL, cp.INFEASIBLE):  # e.g. duplicate rows stall CLARABEL: SCS
            out["clarabel_undecided_scs_used"] = out.get("clarabel_undecided_scs_used", 0) + 1
            ref = hard.solve(solver=cp.SCS, eps_abs=1e-12, eps_rel=1e-12, max_iters=200000)
        if hard.problem.status == cp.OPTIMAL:
            out["feasible"] += 1
            out["max_err_feasible"] = max(out["max_err_feasible"], float(np.abs(action[i] - ref).max()))
            out["not_solved_where_feasible"] += rep.solver_status[i] != STATUS_SOLVED
            out["relaxed_where_feasible"] += rep.solver_status[i] == STATUS_RELAXED
        elif hard.problem.status == cp.INFEASIBLE:
            out["infeasible"] += 1
            out["relaxed_where_infeasible"] += rep.solver_status[i] == STATUS_RELAXED
        else:
            out["undecided"] += 1
    return out


def test_binding_states_match_cvxpy_twin_and_relax_only_when_infeasible():
    """Set SSA_COMPARE_STATES=10000 to run the issue's full comparison."""
    import os

    n = int(os.environ.get("SSA_COMPARE_STATES", 250))
    x, u = binding_states(n, 40)
    r = compare_with_cvxpy(x, u)
    print(r)
    assert r["feasible"] > 0.2 * n and r["infeasible"] > 0.2 * n  # both kinds are exercised
    assert r["max_err_feasible"] <= 1e-6 and r["not_solved_where_feasible"] == 0
    assert r["relaxed_where_infeasible"] == r["infeasible"] and r["undecided"] == 0


@pytest.mark.parametrize(
    "field, bad",
    [(f, b) for f in ("d_min", "k", "eta") for b in (np.nan, np.inf, -1.0, "0.1")]
    + [
        (f, b)
        for f in ("eps_abs", "eps_rel", "feasibility_tol", "constraint_tol")
        for b in (np.nan, np.inf, 0.0, -1e-9)
    ]
    + [("max_iter", 2.5), ("max_iter", 0), ("max_iter", np.inf), ("max_iter", np.nan)],
)
def test_config_rejects_non_finite_and_out_of_range_fields_by_name(field, bad):
    with pytest.raises(ValueError, match=f"^{field} must be"):
        SSAConfig(**{field: bad})


def test_config_rejects_bad_choices_by_name():
    for kw, msg in [
        (dict(solver="cvx"), "solver must be"),
        (dict(layout="dense"), "layout must be"),
        (dict(polish="yes"), "polish must be"),
        (dict(witness_motion=1), "witness_motion must be"),
        (dict(weights=(1.0, np.nan)), "W must be a finite"),
        (dict(weights=(1.0, 2.0, 3.0)), "weights must"),
    ]:
        with pytest.raises(ValueError, match=msg):
            SSAConfig(**kw)
