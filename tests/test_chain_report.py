"""A chain's merged report: the most severe stage's status and safety value, fallback and intervention
if any stage says so; the actuator box filter's checks; the optional reset/last_report protocols."""

import numpy as np
import pytest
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
    Filtered,
    FilterReport,
    ReportingController,
    Resettable,
    SafetyFilter,
    chain,
    status_severity,
)

# the documented order, written out independently of the module's tuple: larger is more severe
RANK = {"passthrough": 0, "clipped": 1, "solved": 2, "relaxed": 3, "fallback": 4, "failed": 5}
CODES = list(RANK)


class Stub:
    """A filter that adds its stage number where it says it intervened, with a scripted report."""

    def __init__(self, number, status, fallback, intervened, value):
        self.number, self.status = number, np.array(status, dtype=object)
        self.fallback, self.intervened, self.value = np.array(fallback), np.array(intervened), np.array(value)
        self.resets = []

    def filter(self, state, nominal):
        out = nominal + self.number * self.intervened[:, None]
        return out, FilterReport(self.intervened.copy(), self.value.copy(), self.status.copy(), self.fallback.copy())

    def reset(self, batch):
        self.resets.append(batch)


@st.composite
def stub_chains(draw):
    batch = draw(st.integers(1, 6))
    stages = []
    for k in range(draw(st.integers(2, 4))):
        status = draw(st.lists(st.sampled_from(CODES), min_size=batch, max_size=batch))
        fallback = draw(st.lists(st.booleans(), min_size=batch, max_size=batch))
        intervened = draw(st.lists(st.booleans(), min_size=batch, max_size=batch))
        # distinct values per stage (stage k: 100 k + item), so the test sees which stage a value came from
        stages.append(Stub(k + 1, status, fallback, intervened, [100.0 * k + i for i in range(batch)]))
    return batch, stages


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(stub_chains())
def test_the_merged_report_agrees_with_the_stages(drawn):
    batch, stages = drawn
    action, rep = chain(*stages).filter(np.zeros((batch, 3)), np.zeros((batch, 1)))
    for i in range(batch):  # brute force per item, against the written-out order
        ranks = [RANK[s.status[i]] for s in stages]
        first_worst = ranks.index(max(ranks))
        assert rep.solver_status[i] == stages[first_worst].status[i]
        assert rep.safety_value[i] == 100.0 * first_worst + i
        assert rep.extras["stage"][i] == first_worst
        assert rep.fallback_used[i] == any(s.fallback[i] for s in stages)
        assert rep.intervened[i] == any(s.intervened[i] for s in stages)
        assert action[i, 0] == sum(s.number for s in stages if s.intervened[i])  # each fed to the next
    assert len(rep.stages) == len(stages)
    for stage, own in zip(stages, rep.stages):
        assert list(own.solver_status) == list(stage.status)


def test_the_severity_order_is_the_documented_one_and_unknown_codes_are_refused():
    codes = [STATUS_PASSTHROUGH, STATUS_CLIPPED, STATUS_SOLVED, STATUS_RELAXED, STATUS_FALLBACK, STATUS_FAILED]
    np.testing.assert_array_equal(status_severity(np.array(codes, dtype=object)), [RANK[c] for c in codes])
    with pytest.raises(ValueError, match="unknown solver status \\['ok'\\]"):
        status_severity(np.array(["solved", "ok"], dtype=object))


def test_a_failed_ssa_stage_is_what_ssa_then_box_reports():
    """The paper's SSA baseline (SSA, then the actuator box): at 1e200 rad/s the SSA stage fails, the
    box stage passes its emergency torque through; the chain must say failed with SSA's value."""
    from comparisons.methods import _ssa_paper
    from slide.scene import Scene

    controller = _ssa_paper(Scene())
    x = np.zeros((2, 8))
    x[0, 2] = 1e200
    action = controller(x)
    rep = controller.last_report
    ssa, box = rep.stages
    assert ssa.solver_status[0] == STATUS_FAILED and box.solver_status[0] == STATUS_PASSTHROUGH  # the premise
    assert rep.solver_status[0] == STATUS_FAILED and rep.fallback_used[0] and rep.intervened[0]
    assert rep.safety_value[0] == ssa.safety_value[0] > 0  # φ > 0: inside SSA's unsafe set, not the box's 0
    assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 20.0)


def test_the_box_refuses_infinite_or_crossed_bounds_and_mismatched_rows():
    with pytest.raises(ValueError, match="must be finite"):
        ActuatorBoxFilter([-np.inf], [np.inf])
    with pytest.raises(ValueError, match="must be finite"):
        ActuatorBoxFilter([0.0, np.nan], [1.0, 1.0])
    with pytest.raises(ValueError, match="low <= high"):
        ActuatorBoxFilter([1.0], [0.0])
    with pytest.raises(ValueError, match="one shape"):
        ActuatorBoxFilter([0.0, 0.0], [1.0])
    with pytest.raises(ValueError, match="state has 3 rows but the nominal action 2"):
        ActuatorBoxFilter([-1.0], [1.0]).filter(np.zeros((3, 4)), np.zeros((2, 1)))


def test_a_nonfinite_nominal_is_a_reported_fallback_to_the_box_centre():
    box = ActuatorBoxFilter([-1.0, 0.0], [3.0, 2.0])  # centre (1, 1)
    nominal = np.array([[np.nan, 5.0], [np.inf, 0.5], [2.0, 0.5], [4.0, 0.5]])
    action, rep = box.filter(np.zeros((4, 2)), nominal)
    np.testing.assert_array_equal(action, [[1.0, 2.0], [1.0, 0.5], [2.0, 0.5], [3.0, 0.5]])
    assert list(rep.solver_status) == [STATUS_FALLBACK, STATUS_FALLBACK, STATUS_PASSTHROUGH, STATUS_CLIPPED]
    np.testing.assert_array_equal(rep.fallback_used, [True, True, False, False])
    np.testing.assert_array_equal(rep.intervened, [True, True, False, True])
    np.testing.assert_array_equal(rep.safety_value, [np.inf, np.inf, 0.0, 1.0])  # 4 is 1 above the bound 3


def test_reset_and_last_report_are_declared_protocols_forwarded_by_wrappers():
    a = Stub(1, ["solved"], [False], [True], [0.0])
    b = Stub(2, ["passthrough"], [False], [False], [0.0])
    chained = chain(a, ActuatorBoxFilter([-9.0], [9.0]), b)  # the box has no state: skipped
    wrapped = Filtered(lambda s: np.zeros((len(s), 1)), chained)
    assert isinstance(chained, SafetyFilter) and isinstance(chained, Resettable)
    assert not isinstance(ActuatorBoxFilter([-1.0], [1.0]), Resettable)
    assert isinstance(wrapped, ReportingController) and wrapped.last_report is None
    wrapped.reset(4)
    assert a.resets == [4] and b.resets == [4]
    wrapped(np.zeros((1, 2)))
    assert wrapped.last_report.solver_status[0] == STATUS_SOLVED
