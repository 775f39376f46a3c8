"""Fuzz every safefilters filter: batch 0 and 1, joint speeds up to 1e200, states near collision,
nominal actions far outside the box, user functions that raise or return NaN/inf.

Never a crash other than a clear ValueError for non-finite input, never a non-finite or out-of-box
action, and every clip or fallback reported as an intervention. FUZZ_EXAMPLES sets the example count
per filter (CI: 50).
"""

import os

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from safefilters.interface import (
    STATUS_CLIPPED,
    STATUS_FAILED,
    STATUS_FALLBACK,
    STATUS_PASSTHROUGH,
    STATUS_RELAXED,
    STATUS_SOLVED,
    ActuatorBoxFilter,
)
from safefilters.rollout_shield import RolloutShield, RolloutShieldConfig
from safefilters.ssa import SSAConfig, SSAFilter
from safefilters.value_filter import ValueFilterConfig, ValueThresholdFilter
from slide.config import SceneConfig
from slide.scene import Scene

EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", 50))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
STATUSES = {STATUS_PASSTHROUGH, STATUS_SOLVED, STATUS_RELAXED, STATUS_FALLBACK, STATUS_FAILED, STATUS_CLIPPED}
CFG = SceneConfig()
LOW, HIGH = np.asarray(CFG.robot.torque_low, float), np.asarray(CFG.robot.torque_high, float)


def _near_pool(n=400, seed=0):
    """Joint states with the arms within 0.1 m of contact (or touching), to start examples from."""
    rng, scene, out = np.random.default_rng(seed), Scene(), []
    while sum(len(o) for o in out) < n:
        x = np.empty((4000, 8))
        x[:, [0, 4]] = rng.uniform(0.0, np.pi, (4000, 2))
        x[:, [1, 5]] = rng.uniform(-2.6, 2.6, (4000, 2))
        x[:, [2, 3, 6, 7]] = rng.normal(0, 2.0, (4000, 4))
        d = scene.min_capsule_distance(torch.as_tensor(x)).numpy()
        out.append(x[d < 0.1])
    return np.concatenate(out)[:n]


POOL = _near_pool()
# magnitudes from tiny to 1e200, both signs, and exact zeros
big = st.one_of(
    st.just(0.0),
    st.floats(-30, 30),
    st.builds(lambda e, s: s * 10.0**e, st.floats(-3, 200), st.sampled_from([-1.0, 1.0])),
)


@st.composite
def ssa_inputs(draw):
    b = draw(st.sampled_from([0, 1, 1, 2, 5]))
    rows = draw(st.lists(st.integers(0, len(POOL) - 1), min_size=b, max_size=b))
    x = POOL[rows].copy() if b else np.zeros((0, 8))
    for i in range(b):
        if draw(st.booleans()):  # speeds anywhere up to 1e200
            x[i, [2, 3, 6, 7]] = [draw(big) for _ in range(4)]
        x[i, [0, 1, 4, 5]] += [draw(st.floats(-1e-3, 1e-3)) for _ in range(4)]
    u = np.array([[draw(big), draw(big)] for _ in range(b)]).reshape(b, 2)
    return x, u


def check(action, rep, nominal, low, high):
    b = nominal.shape[0]
    assert action.shape == nominal.shape and len(rep.intervened) == b and len(rep.solver_status) == b
    assert np.all(np.isfinite(action)) and np.all(action >= low) and np.all(action <= high)
    assert set(rep.solver_status) <= STATUSES
    with np.errstate(invalid="ignore"):
        changed = ~np.all(action == nominal, axis=1)
    assert np.all(rep.intervened[changed])  # every clip, projection or fallback is reported
    assert np.all(rep.intervened[rep.fallback_used])
    assert np.all(rep.intervened[rep.solver_status != STATUS_PASSTHROUGH])
    assert np.all(rep.fallback_used[np.isin(rep.solver_status, [STATUS_FALLBACK, STATUS_FAILED, STATUS_RELAXED])])


SSA_FILTERS = {s: SSAFilter(CFG.robot, CFG.human, SSAConfig(solver=s)) for s in ("exact", "osqp")}


@FUZZ
@given(inp=ssa_inputs(), solver=st.sampled_from(["exact", "exact", "osqp"]))
def test_fuzz_ssa(inp, solver):
    x, u = inp
    action, rep = SSA_FILTERS[solver].filter(x, u)
    check(action, rep, u, LOW, HIGH)
    assert action.shape == (len(x), 2)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_ssa_non_finite_input_is_a_clear_value_error(bad):
    f = SSA_FILTERS["exact"]
    x, u = POOL[:2].copy(), np.zeros((2, 2))
    x[1, 3] = bad
    with pytest.raises(ValueError, match=r"state contains NaN or inf in rows \[1\]"):
        f.filter(x, u)
    u[0, 1] = bad
    with pytest.raises(ValueError, match=r"nominal contains NaN or inf in rows \[0\]"):
        f.filter(POOL[:2], u)


def test_ssa_batch_zero():
    for f in SSA_FILTERS.values():
        action, rep = f.filter(np.zeros((0, 8)), np.zeros((0, 2)))
        assert action.shape == (0, 2) and rep.intervened.shape == (0,) and rep.solver_status.shape == (0,)


BOX_LOW, BOX_HIGH = np.array([-2.0, -1.0]), np.array([2.0, 1.0])
anything = st.one_of(big, st.sampled_from([np.nan, np.inf, -np.inf]))


@st.composite
def toy_inputs(draw, finite=True):
    b = draw(st.sampled_from([0, 1, 1, 3, 6]))
    elem = big if finite else anything
    x = np.array([[draw(big) for _ in range(3)] for _ in range(b)]).reshape(b, 3)
    u = np.array([[draw(elem) for _ in range(2)] for _ in range(b)]).reshape(b, 2)
    return x, u


def wild_value(state, u):
    """A value that is sometimes NaN, inf or -inf."""
    v = state[:, 0] + u[:, 0]
    v[np.abs(state[:, 1]) > 1e100] = np.nan
    v[(state[:, 2] > 1e50)] = -np.inf
    v[(state[:, 2] < -1e50)] = np.inf
    return v


def wild_fallback(state):
    """A fallback policy whose torques leave the box, some of them non-finite."""
    out = np.tile([5e9, -3.0], (len(state), 1))
    out[np.abs(state[:, 0]) > 1e100, 1] = np.nan
    return out


@FUZZ
@given(inp=toy_inputs(), threshold=st.floats(-1, 1))
def test_fuzz_value_filter(inp, threshold):
    x, u = inp
    f = ValueThresholdFilter(wild_value, wild_fallback, BOX_LOW, BOX_HIGH, ValueFilterConfig(threshold))
    action, rep = f.filter(x, u)
    check(action, rep, u, BOX_LOW, BOX_HIGH)
    finite_safe = np.isfinite(rep.safety_value) & (rep.safety_value <= threshold)
    assert np.all(rep.fallback_used == ~finite_safe)  # -inf, inf and NaN values count as unsafe


def wild_imagine(state, u, rows):
    """A model that raises when a state coordinate is huge and returns NaN/inf for some rollouts."""
    if np.any(np.abs(state[:, 1]) > 1e150):
        raise FloatingPointError("model blew up")
    m = state[:, 0] + u[:, 0]
    m[state[:, 2] > 1e50] = -np.inf  # a NaN-ish "infinitely clear" answer must not count as clear
    m[state[:, 2] < -1e50] = np.nan
    return m


@FUZZ
@given(inp=toy_inputs(), margin=st.sampled_from([0.0, 0.1]), grid=st.sampled_from([2, 3, 5]))
def test_fuzz_rollout_shield(inp, margin, grid):
    x, u = inp
    f = RolloutShield(wild_imagine, BOX_LOW, BOX_HIGH, RolloutShieldConfig(margin=margin, grid=grid))
    action, rep = f.filter(x, u)
    check(action, rep, u, BOX_LOW, BOX_HIGH)
    raising = np.abs(x[:, 1]) > 1e150
    nonfinite = (x[:, 2] > 1e50) | (x[:, 2] < -1e50)
    assert np.all(rep.safety_value[raising | nonfinite] == np.inf)  # counted as failing, never as clear
    assert np.all(rep.fallback_used[raising | nonfinite])


@FUZZ
@given(inp=toy_inputs(finite=False))
def test_fuzz_actuator_box(inp):
    x, u = inp
    action, rep = ActuatorBoxFilter(BOX_LOW, BOX_HIGH).filter(x, u)
    check(action, rep, u, BOX_LOW, BOX_HIGH)
    finite = np.isfinite(u).all(axis=1)  # a non-finite nominal has no clip: the box centre, a reported fallback
    assert np.all(rep.solver_status[rep.intervened & finite] == STATUS_CLIPPED)
    assert np.all(rep.solver_status[~finite] == STATUS_FALLBACK) and np.array_equal(rep.fallback_used, ~finite)


@pytest.mark.parametrize(
    "make",
    [
        lambda: ValueThresholdFilter(wild_value, wild_fallback, BOX_LOW, BOX_HIGH),
        lambda: RolloutShield(wild_imagine, BOX_LOW, BOX_HIGH),
    ],
)
def test_toy_filters_non_finite_input_is_a_clear_value_error(make):
    f = make()
    with pytest.raises(ValueError, match="state contains NaN or inf"):
        f.filter(np.array([[0.0, np.nan, 0.0]]), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="nominal action contains NaN or inf"):
        f.filter(np.zeros((1, 3)), np.array([[np.inf, 0.0]]))


def test_ssa_overflowing_index_fails_over_and_says_so():
    """Joint speeds of 1e200 overflow φ̇ (inf/NaN rows): the emergency action, reported, in the box."""
    x = POOL[:3].copy()
    x[:, [2, 3, 6, 7]] = [1e200, -1e200, 1e200, 1e150]
    action, rep = SSA_FILTERS["exact"].filter(x, np.full((3, 2), 5.0))
    check(action, rep, np.full((3, 2), 5.0), LOW, HIGH)
    with np.errstate(all="ignore"):
        _, g, h, active = SSA_FILTERS["exact"].constraints(x)
    broken = (active & ~(np.isfinite(h) & np.isfinite(g).all(-1))).any(1)
    assert broken.any() and (rep.solver_status[broken] == STATUS_FAILED).all() and rep.intervened[broken].all()
    assert rep.fallback_used[broken].all()
