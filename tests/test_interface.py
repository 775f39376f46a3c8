"""The filter interface: the README example runs, wrapping and chaining behave, reports are explicit."""

import re
from pathlib import Path

import numpy as np
import pytest

from safefilters.interface import (
    STATUS_PASSTHROUGH,
    ActuatorBoxFilter,
    Controller,
    Filtered,
    FilterReport,
    SafetyFilter,
    chain,
    check_batch,
    clip_to_box,
)

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks(text):
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_readme_examples_run():
    blocks = python_blocks(README.read_text())
    assert blocks, "README should hold a runnable python example"
    for code in blocks:
        exec(compile(code, str(README), "exec"), {})


class Shift:
    """A toy filter adding a constant, to observe chaining order."""

    def __init__(self, delta):
        self.delta = delta

    def filter(self, state, nominal):
        out = nominal + self.delta
        return out, FilterReport(
            np.ones(len(out), bool), np.zeros(len(out)), np.full(len(out), "solved", object), np.zeros(len(out), bool)
        )


def test_chain_feeds_each_output_to_the_next_and_merges_reports():
    box = ActuatorBoxFilter([-1.0], [1.0])
    act, rep = chain(Shift(5.0), box).filter(np.zeros((2, 3)), np.zeros((2, 1)))
    assert np.all(act == 1.0)  # shifted to 5, then clipped: order matters
    act2, _ = chain(box, Shift(5.0)).filter(np.zeros((2, 3)), np.zeros((2, 1)))
    assert np.all(act2 == 5.0)
    assert rep.intervened.all() and len(rep.stages) == 2


def test_protocols_are_structural():
    """Anything with the right method is a filter (no base class needed), and nothing without it is."""

    class NotAFilter:
        def __call__(self, state):
            return state

    assert isinstance(ActuatorBoxFilter([-1.0], [1.0]), SafetyFilter) and isinstance(Shift(1.0), SafetyFilter)
    assert not isinstance(NotAFilter(), SafetyFilter) and not isinstance(object(), Controller)
    assert isinstance(NotAFilter(), Controller)


def test_box_filter_passthrough_and_nonfinite():
    box = ActuatorBoxFilter([-1.0, -2.0], [1.0, 2.0])
    act, rep = box.filter(np.zeros((2, 4)), np.array([[0.5, -1.0], [np.nan, 9.0]]))
    np.testing.assert_array_equal(act, [[0.5, -1.0], [0.0, 2.0]])
    assert rep.solver_status[0] == STATUS_PASSTHROUGH and not rep.intervened[0] and rep.intervened[1]
    assert rep.solver_status[1] == "fallback" and rep.fallback_used[1]  # a NaN has no clip: the box centre
    assert np.all(np.isfinite(act))


def test_check_number_names_the_field():
    import pytest

    from safefilters.interface import check_number

    check_number("x", 0.0, 0.0)
    for bad in (np.nan, np.inf, -np.inf, "1", None, True, -1e-9):
        with pytest.raises(ValueError, match="^speed must be a finite number >= 0.0"):
            check_number("speed", bad, 0.0)
    with pytest.raises(ValueError, match="tol must be a finite number > 0"):
        check_number("tol", 0.0, 0.0, strict_low=True)


def test_clip_to_box_never_leaves_the_box():
    rng = np.random.default_rng(0)
    a = rng.normal(0, 100, (100, 2))
    a[::7, 0] = np.inf
    a[::5, 1] = np.nan
    out = clip_to_box(a, np.array([-1.0, -3.0]), np.array([2.0, 3.0]))
    assert np.all(np.isfinite(out)) and np.all(out >= [-1, -3]) and np.all(out <= [2, 3])


def test_check_batch_errors():
    with pytest.raises(ValueError, match=r"shape \(B, 3\)"):
        check_batch("state", np.zeros(3), 3)
    with pytest.raises(ValueError, match="NaN"):
        check_batch("state", np.array([[0.0, np.nan, 1.0]]), 3)


def test_filtered_wraps_controller():
    safe = Filtered(lambda s: np.full((len(s), 1), 3.0), ActuatorBoxFilter([-1.0], [1.0]))
    assert np.all(safe(np.zeros((4, 2))) == 1.0) and safe.last_report.intervened.all()
