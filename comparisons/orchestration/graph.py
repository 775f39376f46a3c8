"""One task graph for `slide sweep` and `slide reproduce --retrain`: tasks, two backends, one runner.

A task is a plain dict (so Ray can ship it to another machine): its `id`, the `job` it runs and the
job's `params` (comparisons.orchestration.jobs), the ids it `needs`, the files it makes (`outputs`; it
is done when they all exist), the command a user would type for it (`command`, logged), the CPUs and
GPUs it takes, the directory it works in (`cwd`) and the folder of its log and started marker
(`out`, see comparisons.manifest.task_file).

`run_graph` starts each task once everything it needs is done, on a backend:

    LocalBackend(workers)   a process per task on this machine, at most `workers` CPUs busy
    RayBackend(address)     Ray tasks on a local Ray or a cluster, retried when a worker dies

Both run `execute`, which works in the task's directory with its threads, marks the task started,
logs to its log file and runs its job; a training job resumes its checkpoint, so a task run again
(after a kill, or by Ray's retry) repeats no finished work.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import multiprocessing.connection
import os
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from comparisons.manifest import task_file
from comparisons.orchestration.jobs import resolve_job, resumes
from slide.io import atomic_write_json, git_commit

__all__ = [
    "execute",
    "is_done",
    "log_command",
    "LocalBackend",
    "RayBackend",
    "RAY_MISSING",
    "TaskError",
    "error_line",
    "run_graph",
]

RAY_MISSING = "slide sweep runs its tasks on Ray, which is not installed here: pip install '.[distributed]'"


def is_done(task: dict) -> bool:
    """A task is done when all its outputs exist (each is written atomically, the last one last); one
    that names none (a retrain stage) is never done before it runs."""
    return bool(task["outputs"]) and all(Path(p).is_file() for p in task["outputs"])


def log_command(task: dict) -> str:
    """The command this attempt of the task stands for: a training run's resume where it has a checkpoint."""
    if task["job"] == "train-policy" and resumes(task["params"]) and task.get("resume_command"):
        return task["resume_command"]
    return task["command"]


def execute(task: dict, session: str = "") -> dict:
    """Run one task here (a worker process, or any process) and return {wall_time_s, commit, command, host}.

    It works in the task's directory with `num_cpus` threads (OMP_NUM_THREADS and torch's), marks
    itself started (for the progress line), logs to OUT/tasks/<id>.log, and runs its job unless its
    outputs exist already."""
    t0 = time.time()
    if os.path.isdir(task["cwd"]):
        os.chdir(task["cwd"])
    threads = max(1, int(task["num_cpus"]))
    os.environ["OMP_NUM_THREADS"] = str(threads)  # a fresh process: torch reads it when the job imports it
    if "torch" in sys.modules:  # a reused worker (Ray) has torch loaded already
        sys.modules["torch"].set_num_threads(threads)
    out = Path(task["out"])
    info = {"session": session, "host": socket.gethostname(), "pid": os.getpid(), "started": t0}
    atomic_write_json(task_file(out, task["id"], ".started.json"), info, indent=None)
    command = log_command(task)
    if not is_done(task):
        job = resolve_job(task["job"])
        with (
            open(task_file(out, task["id"], ".log"), "a") as f,
            contextlib.redirect_stdout(f),
            contextlib.redirect_stderr(f),
        ):
            print(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} {command}", flush=True)
            job(task["params"])
    return {"wall_time_s": round(time.time() - t0, 1), "commit": git_commit(), "host": info["host"], "command": command}


def _execute_into(send, task: dict, session: str) -> None:
    """A LocalBackend worker: `execute`, its result or its error sent back through the pipe."""
    try:
        send.send((True, execute(task, session)))
    except BaseException as e:  # the driver raises it in result(), as it would a Ray task's
        text = str(e).strip().splitlines()
        send.send((False, f"{type(e).__name__}: {text[0] if text else ''}"))


@dataclass(eq=False)
class _LocalTask:
    task: dict
    session: str
    process: Any = None
    receive: Any = None
    outcome: tuple | None = field(default=None)
    attempts: int = 0


# what the local workers' server imports once, so that each task's process starts warm
WORKER_PRELOAD = ["torch", "slide.scene", "slide.train_policy", "comparisons.orchestration.jobs"]


def _fresh_process_context(preload: list[str]):
    """Processes forked from a server that has imported `preload` and nothing of the driver
    (forkserver; the server is this process's one, started at its first use), or spawned where there
    is no forkserver (Windows)."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(preload)
    return ctx


class LocalBackend:
    """Each task in a fresh process on this machine (no state of the driver leaks in), started
    once its CPUs are free: at most `workers` CPUs busy (a task larger than that runs alone). A task
    whose process dies without an answer (killed, or out of memory) is started again, up to
    `max_retries` times, as Ray retries a task whose worker died; a training job then resumes its
    checkpoint. A task that raises is not retried. `preload`: what the worker server imports once
    (default WORKER_PRELOAD)."""

    def __init__(self, workers: int = 1, max_retries: int = 3, preload: list[str] | None = None):
        if workers < 1 or max_retries < 0:
            raise ValueError(f"need workers >= 1 and max_retries >= 0, got {workers} and {max_retries}")
        self.workers, self.max_retries = workers, max_retries
        self.context = _fresh_process_context(WORKER_PRELOAD if preload is None else preload)
        self.queued: list[_LocalTask] = []
        self.running: list[_LocalTask] = []

    def capacity(self) -> float:
        return float(self.workers)

    def submit(self, task: dict, session: str) -> _LocalTask:
        handle = _LocalTask(task, session)
        self.queued.append(handle)
        self._start_what_fits()
        return handle

    def _start_what_fits(self) -> None:
        while self.queued:
            busy = sum(h.task["num_cpus"] for h in self.running)
            if self.running and busy + self.queued[0].task["num_cpus"] > self.workers:
                return
            h = self.queued.pop(0)
            h.receive, send = self.context.Pipe(duplex=False)
            h.process = self.context.Process(target=_execute_into, args=(send, h.task, h.session), name=h.task["id"])
            h.process.start()
            h.attempts += 1
            send.close()
            self.running.append(h)

    def _collect(self, h: _LocalTask) -> bool:
        """Read an ended task's answer; False if its process died without one and it is queued again."""
        try:
            h.outcome = h.receive.recv()
        except EOFError:
            h.outcome = None
        h.process.join()
        self.running.remove(h)
        if h.outcome is None:
            if h.attempts <= self.max_retries:
                self.queued.insert(0, h)
                return False
            h.outcome = (False, f"its process died {h.attempts} times (last exit code {h.process.exitcode})")
        return True

    def wait(self, handles: list, timeout: float) -> list:
        """The handles among `handles` whose task has ended (waiting up to `timeout` s for one)."""
        live = [h for h in handles if h in self.running]
        ready = multiprocessing.connection.wait([h.receive for h in live], timeout) if live else []
        ended = [h for h in live if h.receive in ready and self._collect(h)]
        self._start_what_fits()
        return ended

    def result(self, handle: _LocalTask) -> dict:
        assert handle.outcome is not None, "result() of a task that has not ended"
        ok, value = handle.outcome
        if not ok:
            raise TaskError(value)
        return value

    def close(self) -> None:
        """Stop what still runs (a failed graph that stops early, or an interrupted driver)."""
        self.queued.clear()
        for h in self.running:
            h.process.terminate()
            h.process.join(10)
        self.running.clear()


class RayBackend:
    """Ray as the executor: a local Ray with the cores this process may use (its CPU affinity, as
    `taskset` or a cpuset sets it), or the cluster at `address` (a Ray already initialised in this
    process, e.g. by a test, is used as it is)."""

    def __init__(self, address: str | None = None, max_retries: int = 3):
        try:
            import ray
        except ImportError:
            raise ValueError(RAY_MISSING) from None
        self.ray, self.max_retries = ray, max_retries
        self.owned = not ray.is_initialized()
        address = address or os.environ.get("RAY_ADDRESS")  # Ray's own way to name a cluster
        if self.owned:
            from comparisons.parallel import default_workers

            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # a local Ray reports nothing unless asked to
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            ray.init(address=address, **kw) if address else ray.init(num_cpus=default_workers(), **kw)
        self.remote = ray.remote(execute)

    def capacity(self) -> float:
        return float(self.ray.cluster_resources().get("CPU", 1.0))

    def submit(self, task: dict, session: str):
        return self.remote.options(
            num_cpus=task["num_cpus"],
            num_gpus=task["num_gpus"],
            max_retries=self.max_retries,
            retry_exceptions=False,
            name=task["id"],
        ).remote(task, session)

    def wait(self, handles: list, timeout: float) -> list:
        ready, _ = self.ray.wait(handles, num_returns=1, timeout=timeout)
        return self.ray.wait(handles, num_returns=len(handles), timeout=0)[0] if ready else []

    def result(self, handle) -> dict:
        return self.ray.get(handle)

    def close(self) -> None:
        if self.owned:
            self.ray.shutdown()


class TaskError(RuntimeError):
    """A task that failed in its worker: the message names the error it raised there."""


def error_line(e: BaseException) -> str:
    if isinstance(e, TaskError):
        return str(e)[:300]
    cause = getattr(e, "cause", None) or e  # a RayTaskError carries the task's own exception
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[0] if text else ''}"[:300]


def _submit_ready(tasks: list[dict], runs: dict, pending: dict, backend, session: str) -> bool:
    """Submit every queued task whose needs are done; fail those whose needs failed. True if a status changed."""
    changed = False
    for t in tasks:
        r = runs[t["id"]]
        if r["status"] != "queued" or t["id"] in pending.values():
            continue
        deps = [runs[n]["status"] for n in t["needs"]]
        if "failed" in deps:
            r.update(status="failed", error=f"needs {', '.join(t['needs'])}, which failed")
            changed = True
        elif all(d == "done" for d in deps):
            pending[backend.submit(t, session)] = t["id"]
            r["attempts"] = r.get("attempts", 0) + 1
    return changed


def _nothing_can_start(tasks: list[dict], runs: dict) -> bool:
    return not any(
        runs[t["id"]]["status"] == "queued" and all(runs[n]["status"] in ("done", "failed") for n in t["needs"])
        for t in tasks
    )


def run_graph(
    tasks: list[dict],
    runs: dict,
    backend,
    session: str,
    on_change: Callable[[dict], None] = lambda pending: None,
    stop_on_failure: bool = False,
    poll_s: float = 2.0,
) -> None:
    """Run the queued tasks of `runs` (id -> record with a `status`: queued, running, done or failed)
    on `backend`, each once its needs are done, updating the records in place (status, error, and
    the task's wall time, commit, command and host). `on_change(pending)` is called after each
    round (pending: handle -> task id), e.g. to save a manifest and print progress. A task whose
    need failed fails too; with `stop_on_failure` the first failure stops everything (the backend
    is closed) and is raised."""
    pending: dict = {}
    while True:
        _submit_ready(tasks, runs, pending, backend, session)
        for h in backend.wait(list(pending), timeout=poll_s) if pending else []:
            tid = pending.pop(h)
            r = runs[tid]
            try:
                r.update(backend.result(h), status="done", error=None)
            except Exception as e:  # the task's own error (its log says more), or its worker died too often
                r.update(status="failed", error=error_line(e))
                if stop_on_failure:
                    backend.close()
                    on_change(pending)
                    raise TaskError(f"{tid} failed: {r['error']}") from e
        on_change(pending)
        if not pending and _nothing_can_start(tasks, runs):
            return  # nothing running and nothing left that could start
