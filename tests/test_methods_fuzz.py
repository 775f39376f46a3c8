"""Every method of the comparison, fuzzed (issue 29): batches of 0 to 3 states, joint speeds up to
1e200 rad/s, configurations near collision. Never a crash but a clear ValueError for non-finite
input; never a non-finite or out-of-box torque; a filter's clip or fallback is reported as an
intervention. FUZZ_EXAMPLES sets the examples per method (CI: a few)."""

import os

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from comparisons.methods import METHODS, build
from slide.scene import Scene

EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "12"))
SCENE = Scene()
LIMIT = np.asarray(SCENE.config.robot.torque_limit)
_controllers: dict[str, object] = {}


def controller(name: str):
    if name not in _controllers:
        _controllers[name] = build(name, SCENE)
    return _controllers[name]


speeds = st.one_of(st.floats(-5, 5), st.sampled_from([100.0, -1e3, 1e6, 1e200, -1e200]))


@st.composite
def batches(draw):
    n = draw(st.integers(0, 3))
    seed = draw(st.integers(0, 2**31 - 1))
    x = SCENE.sample_initial_states(n, torch.Generator().manual_seed(seed)).numpy() if n else np.zeros((0, 8))
    for i in range(n):
        if draw(st.booleans()):  # near collision: the human's joints copy a rotated robot pose
            x[i, 4:6] = x[i, 0:2] + draw(st.floats(-0.3, 0.3))
        x[i, [2, 3, 6, 7]] = [draw(speeds) for _ in range(4)]
    return x


@pytest.mark.parametrize("name", sorted(METHODS))
def test_every_method_is_finite_in_the_box_and_reports_what_it_did(name):
    ctrl = controller(name)

    @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
    @given(batches())
    def check(x):
        if hasattr(ctrl, "reset"):
            ctrl.reset(len(x))
        u = ctrl(x)
        assert u.shape == (len(x), 2)
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= LIMIT + 1e-9)
        report = getattr(ctrl, "last_report", None)
        if report is not None:
            assert np.all(report.intervened[report.fallback_used])  # a fallback is an intervention
            clipped = report.solver_status == "clipped"
            assert np.all(report.intervened[clipped])

    check()


@pytest.mark.parametrize("name", sorted(METHODS))
def test_non_finite_input_is_a_clear_error(name):
    ctrl = controller(name)
    x = SCENE.sample_initial_states(2, torch.Generator().manual_seed(0)).numpy()
    x[1, 3] = np.inf
    if hasattr(ctrl, "reset"):
        ctrl.reset(2)
    with pytest.raises(ValueError, match="NaN or inf"):
        ctrl(x)
