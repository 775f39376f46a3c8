"""Closed-loop runs in spawned processes give the same outcomes, bit for bit, as the same runs here.

The episodes last 3 s (30 control steps) instead of the scene's 15 s: enough for every outcome the
runs report to occur (SSA interventions and fallbacks, a collision, a completion, timeouts, human
goal switches), and the scene config is what the workers receive, so it travels like the default."""

import numpy as np
import pytest

from comparisons.parallel import RunJob, run_jobs
from slide.config import SceneConfig

SHORT = SceneConfig(episode_time=3.0)


def test_runs_in_two_processes_equal_the_runs_in_this_one():
    jobs = [RunJob("ssa", "adversarial", 6, 4, record=True), RunJob("nosafety", "stubborn", 6, 4, record=True)]
    here = run_jobs(jobs, SHORT, workers=1, progress=False)
    there = run_jobs(jobs, SHORT, workers=2, progress=False)
    ssa, nominal = here[jobs[0]], here[jobs[1]]
    # what is compared is not all zeros: the filter acts and falls back, and every kind of ending occurs
    assert ssa.interventions.any() and ssa.fallbacks.any() and ssa.human_switches.any()
    assert nominal.collision.any() and nominal.completion.any() and (ssa.end_step == SHORT.steps).any()
    assert ssa.trajectory["state"].shape == (6, SHORT.steps + 1, 8)
    for job in jobs:
        a, b = here[job], there[job]
        for name in ("collision", "completion", "end_step", "human_switches", "interventions", "fallbacks"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (job, name)
        assert a.trajectory.keys() == b.trajectory.keys()
        for name, arr in a.trajectory.items():
            assert arr.tobytes() == b.trajectory[name].tobytes(), (job, name)


def test_a_worker_count_below_one_is_refused():
    with pytest.raises(ValueError, match="workers"):
        run_jobs([RunJob("nosafety", "stubborn", 2, 0)], SceneConfig(), workers=0)
