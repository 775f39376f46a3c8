"""The value-threshold filter switches exactly where the value says, and never leaves the box."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from safefilters.interface import ActuatorBoxFilter, Filtered, chain
from safefilters.value_filter import ValueFilterConfig, ValueThresholdFilter

LOW, HIGH = np.array([-2.0, -1.0]), np.array([2.0, 1.0])


def value(state, u):
    """A closed-form toy value: unsafe when the first state coordinate plus the first action is positive."""
    return state[:, 0] + u[:, 0]


def fallback(state):
    return np.tile([-2.0, 0.0], (len(state), 1))


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, (8, 3), elements=st.floats(-3, 3)), arrays(np.float64, (8, 2), elements=st.floats(-5, 5)),
       st.floats(-1, 1))
def test_switches_exactly_where_value_exceeds_threshold(state, nominal, threshold):
    f = ValueThresholdFilter(value, fallback, LOW, HIGH, ValueFilterConfig(threshold))
    action, rep = f.filter(state, nominal)
    clipped = np.clip(nominal, LOW, HIGH)
    unsafe = value(state, clipped) > threshold
    np.testing.assert_array_equal(rep.fallback_used, unsafe)
    np.testing.assert_array_equal(action[~unsafe], clipped[~unsafe])
    np.testing.assert_array_equal(action[unsafe], fallback(state[unsafe]))
    assert np.all(np.isfinite(action)) and np.all(action >= LOW) and np.all(action <= HIGH)


def test_nan_value_counts_as_unsafe():
    f = ValueThresholdFilter(lambda s, u: np.full(len(s), np.nan), fallback, LOW, HIGH)
    _, rep = f.filter(np.zeros((2, 3)), np.zeros((2, 2)))
    assert rep.fallback_used.all()


def test_chains_with_other_filters():
    f = ValueThresholdFilter(value, fallback, LOW, HIGH)
    safe = Filtered(lambda s: np.full((len(s), 2), 9.0), chain(ActuatorBoxFilter(LOW, HIGH), f))
    a = safe(np.array([[-5.0, 0, 0], [0.5, 0, 0]]))
    np.testing.assert_array_equal(a, [[2.0, 1.0], [-2.0, 0.0]])
    assert safe.last_report.stages[1].fallback_used.tolist() == [False, True]
