"""The rollout shield keeps the nominal action exactly where its imagined rollout is clear, and otherwise
takes the closest clear candidate (checked by brute force over the grid), or says it fell back."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from safefilters.interface import Filtered
from safefilters.rollout_shield import RolloutShield, RolloutShieldConfig, candidate_grid

LOW, HIGH = np.array([-2.0, -1.0]), np.array([2.0, 1.0])


def toy_imagine(state, u, rows):
    """Closed-form worst margin of a toy rollout: the first state coordinate plus the first action."""
    return state[:, 0] + u[:, 0]


def brute_force(state_row, nominal_row, margin, per_dim):
    """The shield's choice for one row, by enumerating the grid in plain Python."""
    axes = [np.linspace(lo, hi, per_dim) for lo, hi in zip(LOW, HIGH)]
    scale = 0.5 * (HIGH - LOW)
    clear, best_any = [], None
    for c in itertools.product(*axes):
        c = np.array(c)
        m = state_row[0] + c[0]
        if best_any is None or m < best_any[0]:
            best_any = (m, c)
        if m <= -margin:
            clear.append((float((((c - nominal_row) / scale) ** 2).sum()), c))
    if clear:
        return min(clear, key=lambda t: t[0])[1], False
    return best_any[1], True


@settings(max_examples=60, deadline=None)
@given(
    arrays(np.float64, (6, 3), elements=st.floats(-3, 3)),
    arrays(np.float64, (6, 2), elements=st.floats(-5, 5)),
    st.sampled_from([0.0, 0.1, 0.5]),
    st.sampled_from([2, 3, 5]),
)
def test_keeps_clear_nominals_and_takes_the_closest_clear_candidate(state, nominal, margin, per_dim):
    f = RolloutShield(toy_imagine, LOW, HIGH, RolloutShieldConfig(margin=margin, grid=per_dim))
    action, rep = f.filter(state, nominal)
    clipped = np.clip(nominal, LOW, HIGH)
    clear = state[:, 0] + clipped[:, 0] <= -margin
    was_clipped = np.any(clipped != nominal, axis=1)
    np.testing.assert_array_equal(rep.intervened, ~clear | was_clipped)
    np.testing.assert_array_equal(rep.solver_status == "clipped", clear & was_clipped)
    np.testing.assert_array_equal(action[clear], clipped[clear])
    for i in np.flatnonzero(~clear):
        want, fell_back = brute_force(state[i], clipped[i], margin, per_dim)
        np.testing.assert_allclose(action[i], want)
        assert rep.fallback_used[i] == fell_back
        assert rep.solver_status[i] == ("fallback" if fell_back else "solved")
    np.testing.assert_allclose(rep.safety_value, state[:, 0] + clipped[:, 0])
    assert np.all(np.isfinite(action)) and np.all(action >= LOW) and np.all(action <= HIGH)


def test_rows_index_each_rollout_to_its_own_batch_item():
    offsets = np.array([-10.0, 0.5, -10.0, 1.9])  # per-item context only the imaginer knows

    def imagine(state, u, rows):
        return offsets[rows] + u[:, 0]

    action, rep = RolloutShield(imagine, LOW, HIGH, RolloutShieldConfig(grid=5)).filter(
        np.zeros((4, 1)), np.full((4, 2), 1.0)
    )
    assert rep.intervened.tolist() == [False, True, False, True]
    np.testing.assert_allclose(action[[0, 2]], 1.0)
    np.testing.assert_allclose(action[1], [-1.0, 1.0])  # the closest grid point with 0.5 + u0 <= 0
    np.testing.assert_allclose(action[3], [-2.0, 1.0])  # the only clear first coordinate is the box's end
    assert not rep.fallback_used.any()


def test_no_clear_candidate_falls_back_to_the_most_clearance_and_says_so():
    action, rep = RolloutShield(toy_imagine, LOW, HIGH).filter(np.array([[5.0], [-5.0]]), np.array([[1.0, 0.3]] * 2))
    assert rep.fallback_used.tolist() == [True, False] and rep.solver_status.tolist() == ["fallback", "passthrough"]
    assert action[0, 0] == LOW[0]
    np.testing.assert_allclose(rep.extras["chosen_margin"], [5.0 + LOW[0], -4.0])


def test_nan_rollouts_count_as_failing():
    action, rep = RolloutShield(lambda s, u, r: np.full(len(u), np.nan), LOW, HIGH).filter(
        np.zeros((2, 1)), np.zeros((2, 2))
    )
    assert rep.fallback_used.all() and np.all(np.isfinite(action))


def test_wraps_a_controller_and_reports():
    safe = Filtered(lambda s: np.full((len(s), 2), 2.0), RolloutShield(toy_imagine, LOW, HIGH))
    a = safe(np.array([[-5.0], [0.0]]))
    np.testing.assert_allclose(a, [[2.0, 1.0], [0.0, 1.0]])  # nominal clipped; the closest clear candidate
    assert safe.last_report.intervened.tolist() == [True, True]  # the first was clipped: an intervention too
    assert safe.last_report.solver_status.tolist() == ["clipped", "solved"]


def test_bad_inputs_say_what_is_wrong():
    f = RolloutShield(toy_imagine, LOW, HIGH)
    with pytest.raises(ValueError, match="nominal action contains NaN"):
        f.filter(np.zeros((2, 1)), np.array([[0.0, np.nan], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="nominal action must have shape"):
        f.filter(np.zeros((2, 1)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="3 rows but the nominal action 2"):
        f.filter(np.zeros((3, 1)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="imagine returned 1 margins for 2 rollouts"):
        RolloutShield(lambda s, u, r: np.zeros(1), LOW, HIGH).filter(np.zeros((2, 1)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="margin must be"):
        RolloutShieldConfig(margin=-0.1)
    with pytest.raises(ValueError, match="at least 2"):
        RolloutShieldConfig(grid=1)
    for bad in (2.5, "9", None, True):
        with pytest.raises(ValueError, match="grid must be a whole number"):
            RolloutShieldConfig(grid=bad)
    for bad in (np.nan, np.inf, "0.1", True):
        with pytest.raises(ValueError, match="margin must be a finite distance"):
            RolloutShieldConfig(margin=bad)
    with pytest.raises(ValueError, match="lower RolloutShieldConfig.grid"):
        candidate_grid(np.zeros(5), np.ones(5), 9)
    with pytest.raises(ValueError, match="low < high"):
        RolloutShield(toy_imagine, HIGH, LOW)


def test_imagine_that_raises_fails_closed_row_by_row():
    """Issue 29: a model that raises on one row condemns that row's rollouts only, and never crashes."""

    def imagine(state, u, rows):
        if np.any(state[:, 0] > 100):
            raise RuntimeError("model diverged")
        return state[:, 0] + u[:, 0]

    state = np.array([[-5.0], [500.0], [-5.0]])
    action, rep = RolloutShield(imagine, LOW, HIGH).filter(state, np.full((3, 2), 0.5))
    assert rep.intervened.tolist() == [False, True, False] and rep.fallback_used.tolist() == [False, True, False]
    assert rep.safety_value[1] == np.inf and np.all(np.isfinite(action))
    np.testing.assert_array_equal(action[[0, 2]], 0.5)


def test_infinite_rollout_margins_count_as_failing():
    m = np.array([-np.inf, np.inf, -1.0])
    _, rep = RolloutShield(lambda s, u, r: m[r], LOW, HIGH).filter(np.zeros((3, 1)), np.zeros((3, 2)))
    assert rep.intervened.tolist() == [True, True, False] and rep.fallback_used.tolist() == [True, True, False]


def test_batch_zero_and_non_finite_state():
    calls = []
    f = RolloutShield(lambda s, u, r: calls.append(1) or s[:, 0], LOW, HIGH)
    action, rep = f.filter(np.zeros((0, 1)), np.zeros((0, 2)))
    assert action.shape == (0, 2) and rep.intervened.shape == (0,) and not calls
    with pytest.raises(ValueError, match=r"state contains NaN or inf in rows \[1\]"):
        f.filter(np.array([[0.0], [np.inf]]), np.zeros((2, 2)))
