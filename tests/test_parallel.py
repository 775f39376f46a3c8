"""Closed-loop runs in spawned processes give the same outcomes, bit for bit, as the same runs here."""

import numpy as np

from comparisons.parallel import RunJob, run_jobs
from slide.config import SceneConfig


def test_runs_in_two_processes_equal_the_runs_in_this_one():
    jobs = [RunJob("ssa", "adversarial", 6, 4, record=True), RunJob("nosafety", "stubborn", 6, 4, record=True)]
    here = run_jobs(jobs, SceneConfig(), workers=1, progress=False)
    there = run_jobs(jobs, SceneConfig(), workers=2, progress=False)
    for job in jobs:
        a, b = here[job], there[job]
        for name in ("collision", "completion", "end_step", "human_switches", "interventions", "fallbacks"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (job, name)
        assert a.trajectory.keys() == b.trajectory.keys()
        for name, arr in a.trajectory.items():
            assert arr.tobytes() == b.trajectory[name].tobytes(), (job, name)


def test_a_worker_count_below_one_is_refused():
    import pytest

    with pytest.raises(ValueError, match="workers"):
        run_jobs([RunJob("nosafety", "stubborn", 2, 0)], SceneConfig(), workers=0)
