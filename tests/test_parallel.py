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


def test_runs_start_longest_first_by_cost_and_trials():
    """The order is the measured cost per trial times the trials; a method without a cost goes first."""
    from comparisons.parallel import RUN_COST, longest_first

    assert "mpsf" not in RUN_COST and RUN_COST["slide"] > RUN_COST["ssa"] > RUN_COST["nosafety"]
    jobs = [
        RunJob("nosafety", "stubborn", 1000, 0),
        RunJob("slide", "stubborn", 10, 0),  # few trials: cheaper than NoSafety's thousand
        RunJob("ssa", "stubborn", 1000, 0),
        RunJob("mpsf", "stubborn", 1000, 0),
        RunJob("slide", "adversarial", 1000, 0),
    ]
    assert [jobs.index(j) for j in longest_first(jobs)] == [3, 4, 2, 0, 1]


def test_a_failing_run_is_raised_and_the_others_stop(monkeypatch):
    """The parent and the pool's feeders share the queue: a run that fails in either is raised by run_jobs,
    and no further run starts (threads stand in for the spawned processes)."""
    from concurrent.futures import ThreadPoolExecutor

    import comparisons.parallel as parallel

    monkeypatch.setattr(parallel, "take", lambda n: ThreadPoolExecutor(n))
    started = []
    real = parallel._run_one

    def run_one(job, *args):
        started.append(job)
        return real(job, *args)

    monkeypatch.setattr(parallel, "_run_one", run_one)
    bad = [RunJob("nosafety", "nobody", 5, 0), RunJob("nosafety", "nobody", 4, 0)]  # more trials: they start first
    later = [RunJob("nosafety", "stubborn", 2, 0), RunJob("nosafety", "stubborn", 3, 0)]
    with pytest.raises(ValueError, match="unknown human"):
        parallel.run_jobs(bad + later, SHORT, workers=2, progress=False)
    assert not set(later) & set(started)  # both workers failed first; nothing after started


def _reference_closed_loop(scene, controller, trials, human_kind):
    """The closed loop written out: every row stepped, controlled and checked at every step."""
    import torch

    from comparisons.evaluate import Trials
    from slide.humans import SimulatedHuman
    from slide.rollout import episode_events

    assert isinstance(trials, Trials)
    n, x = trials.states.shape[0], trials.states.clone()
    human = SimulatedHuman(scene, human_kind, trials.human_goals, torch.Generator().manual_seed(trials.seed + 1))
    active, end = torch.ones(n, dtype=torch.bool), torch.full((n,), scene.config.steps)
    collision, completion, states = torch.zeros(n, dtype=torch.bool), torch.zeros(n, dtype=torch.bool), [x]
    for k in range(scene.config.steps):
        u_r = torch.as_tensor(np.asarray(controller(x.numpy()), dtype=float))
        u_h = human.act(x)
        x_next = scene.step(x, u_r, u_h)
        human.observe(x, u_r, active, x_next=x_next)
        x = torch.where(active[:, None], x_next, x)
        hit, reached = episode_events(scene.failure_margin(x), scene.target_margin(x), active)
        collision, completion = collision | hit, completion | reached
        end = torch.where(hit | reached, torch.full_like(end, k + 1), end)
        active = active & ~(hit | reached)
        states.append(x)
        if not active.any():
            break
    return collision.numpy(), completion.numpy(), end.numpy(), torch.stack(states, 1).numpy()


@pytest.mark.parametrize("method", ["ssa", "slide"])
def test_stepping_only_the_running_trials_gives_the_whole_batch_numbers(method):
    """The closed loop computes the scene, margins and (SSA: a row-wise controller; SLIDE: its plan)
    only for running trials: the outcomes and every recorded state equal, bitwise, those of a loop that
    computes every row at every step."""
    from comparisons.evaluate import Trials, run_closed_loop
    from comparisons.methods import ROWWISE, build, missing_artifact
    from slide.scene import Scene

    if missing_artifact(method):
        pytest.skip(missing_artifact(method))
    scene = Scene(SHORT) if method == "ssa" else Scene()  # SLIDE's checkpoint is the default scene's
    trials = Trials.sample(scene, 6, 4)
    out = run_closed_loop(scene, build(method, scene), "influenceable", trials, record=True, progress=False)
    collision, completion, end, states = _reference_closed_loop(scene, build(method, scene), trials, "influenceable")
    assert (method in ROWWISE) == (method == "ssa")
    assert len(set(out.end_step.tolist())) > 1  # trials end at different steps: some run on alone
    assert np.array_equal(out.collision, collision) and np.array_equal(out.completion, completion)
    assert np.array_equal(out.end_step, end)
    steps = states.shape[1]  # the reference stops when every trial has ended, as the rollout does
    assert out.trajectory["state"][:, :steps].tobytes() == states.tobytes()


def test_a_belief_game_plans_only_the_rows_that_moved():
    """With reuse_plans, rows whose joint state is unchanged keep their plan: the plan equals, bitwise, a
    fresh plan of every row, and only the moved rows were planned."""
    import torch

    from slide.belief_games import BeliefGame
    from slide.predictors import BehaviorPredictor, PredictorConfig

    game, fresh = (BeliefGame(BehaviorPredictor(PredictorConfig(kind="cbp"))) for _ in range(2))
    game.reuse_plans = True
    x1 = game.scene.sample_initial_states(5, torch.Generator().manual_seed(3))
    x2 = x1.clone()
    x2[[1, 3], 2:4] += torch.tensor([0.3, -0.2], dtype=x2.dtype)  # two rows move
    assert x1[4, 2] == 0 and not torch.signbit(x1[4, 2])
    x2[4, 2] = -0.0  # equal, not bitwise: planned again too; rows 0 and 2 keep their state
    planned = []
    inner = game._plan
    game._plan = lambda x: planned.append(x.shape[0]) or inner(x)
    game.plan(x1)
    assert game.plan(x2).numpy().tobytes() == fresh.plan(x2).numpy().tobytes()
    assert planned == [5, 3]
    assert not torch.equal(fresh.plan(x2), fresh.plan(x1))  # the moved rows' plans did change


def test_a_prestarted_pool_goes_to_the_first_run_of_its_size_only(monkeypatch):
    """comparisons.pool's bookkeeping, with a stand-in for the process pool (no process started)."""
    from comparisons import pool

    made = []

    class Stub:
        def __init__(self, n):
            self.n, self.tasks = n, []
            made.append(self)

        def submit(self, fn):
            self.tasks.append(fn)

    monkeypatch.setattr(pool, "_new", Stub)
    monkeypatch.setattr(pool, "_prestarted", {})
    pool.prestart(0)
    assert made == []  # one worker in all: the runs happen here
    pool.prestart(1)
    pool.prestart(1)  # started once
    assert len(made) == 1 and made[0].tasks == [pool._warm_up]
    assert pool.take(1) is made[0]
    assert pool.take(1) is not made[0] and pool.take(2).n == 2  # later runs, or another size: a new pool
