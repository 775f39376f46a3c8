"""Fuzz the CBF-QP, the HOCBF and the generic SSA (the strategies and checks of test_filter_fuzz):
batch 0 to 5, speeds up to 1e200, states near collision, nominal actions far outside the box.

Never a crash but a clear ValueError for non-finite input, never a non-finite or out-of-box action,
and every clip or fallback reported. FUZZ_EXAMPLES sets the example count per test (CI: 50).
"""

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_filter_fuzz import FUZZ, HIGH, LOW, POOL, big, check, ssa_inputs

from safefilters.barriers import SymbolicBarrier
from safefilters.cbf import CBFConfig, CBFFilter, HOCBFConfig, HOCBFFilter
from safefilters.interface import STATUS_FAILED
from safefilters.safety_index import SafetyIndexConfig, index_ssa_filter
from safefilters.systems import ArmDistanceBarrier, ArmIndexBarrier, DoubleIntegrator, SymbolicSystem
from slide.config import SceneConfig

CFG = SceneConfig()
ARM = {
    (kind, solver): (
        CBFFilter(ArmIndexBarrier(CFG.robot, CFG.human, 0.05, 0.05), LOW, HIGH, CBFConfig(alpha=0.5, solver=solver))
        if kind == "cbf"
        else HOCBFFilter(ArmDistanceBarrier(CFG.robot, CFG.human, 0.05), LOW, HIGH, HOCBFConfig(solver=solver))
    )
    for kind in ("cbf", "hocbf")
    for solver in ("exact", "osqp")
}
DI = DoubleIntegrator(radii=(0.5, 0.3), accel_limit=(1.0, 2.0))
_INDEX = DI.safety_index(margin=0.1, k=0.5)
POINT = {
    "cbf": CBFFilter(  # h = −φ of the SSA index: relative degree 1
        SymbolicBarrier(DI, -_INDEX.barrier.expression, relative_degree=1), DI.action_low, DI.action_high
    ),
    "hocbf": HOCBFFilter(DI.distance_barrier(0.1), DI.action_low, DI.action_high, HOCBFConfig(alpha1=2.0)),
    "ssa": index_ssa_filter(_INDEX, DI.action_low, DI.action_high, SafetyIndexConfig(eta=0.2)),
}
_X3 = ca.SX.sym("x", 6)  # a 3-D point mass (m = 3: OSQP and the least-violation LP), two spheres
SPACE = SymbolicSystem(
    _X3, ca.vertcat(_X3[3:6], ca.SX.zeros(3)), ca.vertcat(ca.SX.zeros(3, 3), ca.SX.eye(3)), [-1] * 3, [1] * 3
)
_SPHERES = ca.vertcat(ca.norm_2(_X3[0:3] - ca.DM([0.5, 0, 0])) - 0.4, ca.norm_2(_X3[0:3] - ca.DM([0, 0.5, 0.2])) - 0.3)
POINT["hocbf-3d"] = HOCBFFilter(SymbolicBarrier(SPACE, _SPHERES), SPACE.action_low, SPACE.action_high)
ALL = list(ARM.values()) + list(POINT.values())


@FUZZ
@given(inp=ssa_inputs(), kind=st.sampled_from(["cbf", "hocbf"]), solver=st.sampled_from(["exact", "exact", "osqp"]))
def test_fuzz_arm_cbf_and_hocbf(inp, kind, solver):
    x, u = inp
    action, rep = ARM[kind, solver].filter(x, u)
    check(action, rep, u, LOW, HIGH)


@st.composite
def point_inputs(draw):
    """Double-integrator states: the point near the obstacles, its and their velocities up to 1e200."""
    b = draw(st.sampled_from([0, 1, 1, 2, 5]))
    x = np.zeros((b, DI.state_dim))
    for i in range(b):
        x[i, 0:2] = [draw(st.floats(-1.0, 1.0)) for _ in range(2)]
        x[i, 2:4] = [draw(big) for _ in range(2)]
        x[i, [4, 5, 8, 9]] = [draw(st.floats(-1.0, 1.0)) for _ in range(4)]
        x[i, [6, 7, 10, 11]] = [draw(big) for _ in range(4)]
    u = np.array([[draw(big), draw(big)] for _ in range(b)]).reshape(b, 2)
    return x, u


@FUZZ
@given(inp=point_inputs(), kind=st.sampled_from(sorted(POINT)))
def test_fuzz_point_mass_filters(inp, kind):
    x, u = inp
    if kind == "hocbf-3d":  # the same draws as a 3-D state: position (first 3), velocity (next 3)
        x, u = x[:, [0, 1, 4, 2, 3, 6]], np.column_stack([u, u[:, :1]])
        action, rep = POINT[kind].filter(x, u)
        check(action, rep, u, SPACE.action_low, SPACE.action_high)
        return
    action, rep = POINT[kind].filter(x, u)
    check(action, rep, u, DI.action_low, DI.action_high)


@pytest.mark.parametrize("index", range(len(ALL)))
def test_non_finite_input_is_a_clear_value_error_and_batch_zero_works(index):
    f = ALL[index]
    width = 8 if f in ARM.values() else 6 if f is POINT["hocbf-3d"] else DI.state_dim
    x = POOL[:2].copy() if width == 8 else np.zeros((2, width)) + 2.0
    m = 3 if width == 6 else 2
    for bad in (np.nan, np.inf, -np.inf):
        xb = x.copy()
        xb[1, 3] = bad
        with pytest.raises(ValueError, match=r"state contains NaN or inf in rows \[1\]"):
            f.filter(xb, np.zeros((2, m)))
        u = np.zeros((2, m))
        u[0, 1] = bad
        with pytest.raises(ValueError, match=r"nominal contains NaN or inf in rows \[0\]"):
            f.filter(x, u)
    action, rep = f.filter(np.zeros((0, width)), np.zeros((0, m)))
    assert action.shape == (0, m) and rep.intervened.shape == (0,) and rep.solver_status.shape == (0,)


def test_overflowing_rows_fail_over_and_say_so():
    """Speeds of 1e200 overflow ḧ (inf/NaN rows): the emergency action, reported, in the box."""
    x = np.tile(np.array([0.0, 0.0, 1e200, -1e200, 1.0, 0.0, 0.0, 0.0, -1.0, 0.5, 1e200, 0.0]), (3, 1))
    u = np.full((3, 2), 5.0)
    action, rep = POINT["hocbf"].filter(x, u)
    check(action, rep, u, DI.action_low, DI.action_high)
    assert np.all(rep.solver_status == STATUS_FAILED) and rep.fallback_used.all()
    xa = POOL[:3].copy()
    xa[:, [2, 3, 6, 7]] = [1e200, -1e200, 1e200, 1e150]
    for f in ARM.values():
        action, rep = f.filter(xa, u)
        check(action, rep, u, LOW, HIGH)
        assert (rep.solver_status == STATUS_FAILED).any()


def test_a_barrier_of_another_state_size_is_refused_clearly():
    x = ca.SX.sym("x", 4)
    with pytest.raises(ValueError, match="state symbol only"):
        SymbolicBarrier(DI, 1 - x[0])
