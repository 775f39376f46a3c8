"""Closed-loop runs in spawned processes give the same outcomes, bit for bit, as the same runs here.

The episodes last 3 s (30 control steps) instead of the scene's 15 s: enough for every outcome the
runs report to occur (SSA interventions and fallbacks, a collision, a completion, timeouts, human
goal switches), and the scene config is what the workers receive, so it travels like the default."""

from pathlib import Path

import numpy as np
import pytest

from comparisons.parallel import RunJob, run_jobs
from slide.config import SceneConfig

SHORT = SceneConfig(episode_time=3.0)
ROOT = Path(__file__).resolve().parents[1]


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


def test_a_broken_checkpoint_fails_before_any_worker_starts(tmp_path, monkeypatch):
    """With several workers every learned method's checkpoints are loaded in the parent first: a
    truncated policy fails at once, before a process pool exists (as in one process)."""
    import shutil

    import comparisons.parallel as parallel
    from comparisons.methods import missing_artifact
    from slide.config import SceneConfig
    from slide.io import ArtifactError

    if missing_artifact("robust-ra"):
        pytest.skip(missing_artifact("robust-ra"))
    bad = tmp_path / "robust-ra"
    shutil.copytree(ROOT / "paper_results/checkpoints/robust-ra", bad)
    (bad / "policy.pt").write_bytes(b"")
    pools = []
    monkeypatch.setattr(parallel, "ProcessPoolExecutor", lambda *a, **k: pools.append(1))
    jobs = [
        parallel.RunJob("nosafety", "influenceable", 4, 0),
        parallel.RunJob("robust-ra", "influenceable", 4, 0, policy_dir=str(bad)),
    ]
    with pytest.raises((ArtifactError, ValueError, FileNotFoundError), match="policy.pt"):
        parallel.run_jobs(jobs, SceneConfig(), workers=2, progress=False)
    assert not pools
