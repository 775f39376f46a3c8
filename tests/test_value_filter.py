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
@given(
    arrays(np.float64, (8, 3), elements=st.floats(-3, 3)),
    arrays(np.float64, (8, 2), elements=st.floats(-5, 5)),
    st.floats(-1, 1),
)
def test_switches_exactly_where_value_exceeds_threshold(state, nominal, threshold):
    f = ValueThresholdFilter(value, fallback, LOW, HIGH, ValueFilterConfig(threshold))
    action, rep = f.filter(state, nominal)
    clipped = np.clip(nominal, LOW, HIGH)
    unsafe = value(state, clipped) > threshold
    was_clipped = np.any(clipped != nominal, axis=1)
    np.testing.assert_array_equal(rep.fallback_used, unsafe)
    np.testing.assert_array_equal(rep.intervened, unsafe | was_clipped)
    np.testing.assert_array_equal(rep.solver_status == "clipped", ~unsafe & was_clipped)
    np.testing.assert_array_equal(action[~unsafe], clipped[~unsafe])
    np.testing.assert_array_equal(action[unsafe], fallback(state[unsafe]))
    assert np.all(np.isfinite(action)) and np.all(action >= LOW) and np.all(action <= HIGH)


def test_clipping_a_safe_nominal_is_an_intervention():
    """Issue 29: [1e9, 0] with a safe value used to come back as [20, 0] marked passthrough."""
    low, high = np.array([-20.0, -20.0]), np.array([20.0, 20.0])
    f = ValueThresholdFilter(lambda s, u: np.full(len(s), -1.0), fallback, low, high)
    action, rep = f.filter(np.zeros((2, 3)), np.array([[1e9, 0.0], [3.0, 4.0]]))
    np.testing.assert_array_equal(action, [[20.0, 0.0], [3.0, 4.0]])
    assert rep.intervened.tolist() == [True, False] and rep.fallback_used.tolist() == [False, False]
    assert rep.solver_status.tolist() == ["clipped", "passthrough"]


def test_infinite_values_count_as_unsafe():
    f = ValueThresholdFilter(lambda s, u: np.array([-np.inf, np.inf, -1.0]), fallback, LOW, HIGH)
    _, rep = f.filter(np.zeros((3, 3)), np.zeros((3, 2)))
    assert rep.fallback_used.tolist() == [True, True, False]


def test_batch_zero_and_config_validation():
    import pytest

    calls = []
    f = ValueThresholdFilter(lambda s, u: calls.append(1) or s[:, 0], fallback, LOW, HIGH)
    action, rep = f.filter(np.zeros((0, 3)), np.zeros((0, 2)))
    assert action.shape == (0, 2) and rep.intervened.shape == (0,) and not calls
    for bad in (np.nan, np.inf, "0"):
        with pytest.raises(ValueError, match="threshold must be a finite number"):
            ValueFilterConfig(threshold=bad)
    with pytest.raises(ValueError, match="state has 2 rows but the nominal action 1"):
        f.filter(np.zeros((2, 3)), np.zeros((1, 2)))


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
