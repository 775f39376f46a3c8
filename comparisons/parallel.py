"""Closed-loop runs on every core: one process per (method, human) run, results byte-identical to one process.

A run depends only on its method, human, trial count, seed and scene: the trials are drawn from the
seed (`Trials.sample`) and the human's noise from its own generator (`run_closed_loop`), so a run in
another process gives the same outcomes bit for bit, provided it uses the same torch thread count
(the parent's, passed along). Processes are spawned, not forked: torch's and OpenMP's thread pools
do not survive a fork.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context

import torch

from comparisons.evaluate import Outcomes, Trials, run_closed_loop
from comparisons.methods import NEEDS, build
from slide.config import SceneConfig
from slide.scene import Scene

__all__ = ["RunJob", "check_checkpoints", "default_workers", "run_jobs"]


@dataclass(frozen=True)
class RunJob:
    """One closed-loop run: `method` against the `human` on `trials` trials drawn from `seed`."""

    method: str
    human: str
    trials: int
    seed: int
    record: bool = False  # keep the trajectories (figures)
    policy_dir: str | None = None  # a learned method's checkpoint folder other than the shipped one


def default_workers() -> int:
    """Every core this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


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


def run_jobs(
    jobs: Sequence[RunJob], config: SceneConfig, workers: int | None = None, progress: bool | None = None
) -> dict[RunJob, Outcomes]:
    """Every job's outcomes. With one worker (or one job) the runs happen here, one after another, with
    their progress bars; otherwise in `workers` spawned processes, a line printed as each run ends."""
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    threads = torch.get_num_threads()
    unique = list(dict.fromkeys(jobs))
    if workers == 1 or len(unique) <= 1:
        return {job: _run_one(job, config, threads, progress) for job in unique}
    check_checkpoints(unique, config)
    out: dict[RunJob, Outcomes] = {}
    t0 = time.perf_counter()
    with ProcessPoolExecutor(min(workers, len(unique)), mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(_run_one, job, config, threads): job for job in unique}
        for done, future in enumerate(as_completed(futures), 1):
            job = futures[future]
            out[job] = future.result()
            if progress is not False:
                elapsed = time.perf_counter() - t0
                print(
                    f"slide: {job.method} vs {job.human} done ({done}/{len(unique)} runs, {elapsed:.0f} s)", flush=True
                )
    return {job: out[job] for job in unique}
