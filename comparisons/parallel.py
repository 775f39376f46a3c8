"""Closed-loop runs on every core: one process per (method, human) run, results byte-identical to one process.

A run depends only on its method, human, trial count, seed and scene: the trials are drawn from the
seed (`Trials.sample`) and the human's noise from its own generator (`run_closed_loop`), so a run in
another process gives the same outcomes bit for bit, provided it uses the same torch thread count
(the parent's, passed along). Processes are spawned, not forked (comparisons.pool, which can start
them early).

With `workers` processes the parent is one of them: it runs jobs itself while `workers - 1` spawned
processes run the others (one spawned interpreter fewer to start, and no core idle while it starts).
The runs start longest first (`RUN_COST`) and each worker takes the next one as it finishes, so
the workers end together.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import torch

from comparisons.evaluate import Outcomes, Trials, run_closed_loop
from comparisons.methods import NEEDS, build
from comparisons.pool import default_workers, take
from slide.config import SceneConfig
from slide.scene import Scene

__all__ = ["RUN_COST", "RunJob", "check_checkpoints", "default_workers", "longest_first", "run_jobs"]


@dataclass(frozen=True)
class RunJob:
    """One closed-loop run: `method` against the `human` on `trials` trials drawn from `seed`."""

    method: str
    human: str
    trials: int
    seed: int
    record: bool = False  # keep the trajectories (figures)
    policy_dir: str | None = None  # a learned method's checkpoint folder other than the shipped one


def _run_one(job: RunJob, config: SceneConfig, threads: int, progress: bool | None = False) -> Outcomes:
    torch.set_num_threads(threads)
    scene = Scene(config)
    controller = build(job.method, scene, job.policy_dir)
    batch = Trials.sample(scene, job.trials, job.seed)
    desc = f"{job.method} vs {job.human}"
    return run_closed_loop(scene, controller, job.human, batch, record=job.record, progress=progress, desc=desc)


def check_checkpoints(jobs: Sequence[RunJob], config: SceneConfig) -> None:
    """Load every learned method's checkpoints here, once per (method, folder), as its worker will: a
    missing, corrupt or mismatched one fails before any run starts, as it does in one process."""
    scene = Scene(config)
    for method, policy_dir in dict.fromkeys((j.method, j.policy_dir) for j in jobs if j.method in NEEDS):
        build(method, scene, policy_dir)


# CPU seconds of one 1000-trial run against the influenceable human, in one process with one torch
# thread (measured on a 2-core x86 machine; the other humans' runs are of the same order). They set
# only the order in which runs start, never a result; a method not listed is taken as the costliest.
RUN_COST = {
    "nosafety": 0.7,
    "ssa-paper": 4.4,
    "ssa": 3.2,
    "robust-ra": 0.5,
    "marginal-ra": 0.7,
    "slide": 4.3,
    "slide-filter": 2.0,
}


def longest_first(jobs: Sequence[RunJob]) -> list[RunJob]:
    """`jobs` by expected cost (`RUN_COST` times trials), costliest first; ties keep their order."""
    worst = max(RUN_COST.values())
    return sorted(jobs, key=lambda j: -RUN_COST.get(j.method, worst) * j.trials)


class _Board:
    """The jobs still to run, shared by the parent and the threads that feed the spawned workers."""

    def __init__(self, jobs: Sequence[RunJob], progress: bool | None):
        self.todo, self.total, self.progress = deque(jobs), len(jobs), progress
        self.out: dict[RunJob, Outcomes] = {}
        self.errors: list[BaseException] = []
        self.lock, self.t0 = threading.Lock(), time.perf_counter()

    def take(self) -> RunJob | None:
        """The next job, or None when none is left or a run has failed."""
        with self.lock:
            return self.todo.popleft() if self.todo and not self.errors else None

    def done(self, job: RunJob, outcome: Outcomes) -> None:
        with self.lock:
            self.out[job] = outcome
            if self.progress is not False:
                elapsed = time.perf_counter() - self.t0
                print(
                    f"slide: {job.method} vs {job.human} done ({len(self.out)}/{self.total} runs, {elapsed:.0f} s)",
                    flush=True,
                )

    def failed(self, error: BaseException) -> None:
        with self.lock:
            self.errors.append(error)


def _feed(board: _Board, pool: ProcessPoolExecutor, config: SceneConfig, threads: int) -> None:
    """Keep one spawned worker busy: submit the next job as soon as its last one is back."""
    try:
        while (job := board.take()) is not None:
            board.done(job, pool.submit(_run_one, job, config, threads).result())
    except BaseException as e:  # noqa: BLE001 (handed to the parent, which raises it)
        board.failed(e)


def _run_shared(jobs: Sequence[RunJob], config: SceneConfig, threads: int, workers: int, progress) -> dict:
    """Run `jobs` here and on `workers - 1` spawned processes, each taking the next job when free."""
    board = _Board(jobs, progress)
    with take(workers - 1) as pool:
        feeders = [threading.Thread(target=_feed, args=(board, pool, config, threads)) for _ in range(workers - 1)]
        for t in feeders:
            t.start()
        try:
            while (job := board.take()) is not None:
                board.done(job, _run_one(job, config, threads))
        except BaseException as e:  # the spawned workers stop taking jobs; this one is raised below
            board.failed(e)
        for t in feeders:
            t.join()
    if board.errors:
        raise board.errors[0]
    return board.out


def run_jobs(
    jobs: Sequence[RunJob], config: SceneConfig, workers: int | None = None, progress: bool | None = None
) -> dict[RunJob, Outcomes]:
    """Every job's outcomes, in the order of `jobs`. With one worker (or one job) the runs happen here,
    one after another, with their progress bars; otherwise here and on `workers - 1` spawned
    processes, longest first, a line printed as each run ends."""
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    threads = torch.get_num_threads()
    unique = list(dict.fromkeys(jobs))
    if workers == 1 or len(unique) <= 1:
        return {job: _run_one(job, config, threads, progress) for job in unique}
    check_checkpoints(unique, config)
    out = _run_shared(longest_first(unique), config, threads, min(workers, len(unique)), progress)
    return {job: out[job] for job in unique}
