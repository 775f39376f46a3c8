"""`slide sweep` and `slide sweep-report`: methods x training seeds x scenes as one command.

    slide sweep --methods robust-ra,marginal-ra,slide --seeds 0-4 --out runs/sweeps/NAME
    slide sweep ... --address auto          # join a running Ray cluster instead of starting a local one
    slide sweep-report runs/sweeps/NAME     # the report again, from the folder alone

The tasks of comparisons.orchestration.sweep run as Ray tasks that declare what they need (`num_cpus`, and
`num_gpus` with `--device cuda`), so a cluster schedules them unchanged; the driver here submits
each as soon as what it needs is done, keeps the manifest and prints progress with an estimate of
the time left. A killed worker's task is retried by Ray (`max_retries`) and resumes its checkpoint;
a killed sweep started again with the same command skips what is done and resumes the rest.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import os
import time
import uuid
from pathlib import Path
from typing import TYPE_CHECKING, Any

from comparisons.cli.args import Output, check_device, check_outputs, number, positive_int

if TYPE_CHECKING:
    from comparisons.orchestration.sweep import Request
# comparisons.orchestration.sweep (and the slide modules it needs) is imported where it is used, so that every other
# `slide` command starts as fast as before

RAY_MISSING = "slide sweep runs its tasks on Ray, which is not installed here: pip install '.[distributed]'"


def sweep_args(p: argparse.ArgumentParser) -> None:
    from slide.config import DEFAULT_SCENE

    p.add_argument("--methods", required=True, help="comma-separated: robust-ra, marginal-ra, slide")
    p.add_argument("--seeds", required=True, help="training seeds: 0-4, 1,2 or 0-2,7")
    p.add_argument("--scene", default=DEFAULT_SCENE, help="named scene, or several comma-separated")
    p.add_argument("--preset", default="paper", help="solver preset (slide.presets: paper, quick)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="settings",
        help="a SolverConfig field for every run (repeatable), as in `slide train-policy`",
    )
    p.add_argument("--eval-seeds", default="1,2", help="evaluation seeds (the trials of each)")
    p.add_argument("--trials", type=positive_int, default=1000, help="trials per evaluation seed")
    p.add_argument("--human", default="influenceable", help="influenceable | stubborn | adversarial")
    p.add_argument(
        "--predictors",
        default=None,
        metavar="DIR",
        help="the scene's trained marginal.pt and cbp.pt (default: the shipped ones for the default "
        "scene; for another scene they are trained once, as tasks)",
    )
    p.add_argument("--retrain-predictors", action="store_true", help="train data and predictors even where shipped")
    p.add_argument("--data-trajectories", type=positive_int, default=3000, help="with predictors to train")
    p.add_argument("--predictor-epochs", type=positive_int, default=30, help="with predictors to train")
    p.add_argument("--out", required=True, help="the sweep folder, e.g. runs/sweeps/NAME")
    p.add_argument(
        "--address",
        default=None,
        help="auto | HOST:PORT: join that Ray cluster (default: start "
        "a local Ray with the cores this process may use); the folder must be on storage every node shares",
    )
    p.add_argument(
        "--device", default="cpu", help="cpu | cuda (each training and evaluation task then asks Ray for one GPU)"
    )
    p.add_argument("--cpus-per-run", type=positive_int, default=1, help="num_cpus of each task, its thread count")
    p.add_argument("--max-retries", type=number(int, 0), default=3, help="Ray retries of a task whose worker died")


def request_from_args(a: argparse.Namespace) -> Request:
    """The Request of a `slide sweep` command line; every check fails here, before any work."""
    from comparisons.orchestration.sweep import Request, parse_list, parse_seeds
    from slide import presets
    from slide.config import SCENES
    from slide.policy_io import POLICY_METHODS

    return Request(
        methods=parse_list(a.methods, POLICY_METHODS, "--methods"),
        seeds=parse_seeds(a.seeds),
        scenes=parse_list(a.scene, tuple(SCENES), "--scene"),
        preset=a.preset,
        settings=presets.parse_settings(a.settings),
        eval_seeds=parse_seeds(a.eval_seeds, "--eval-seeds"),
        trials=a.trials,
        human=a.human,
        predictors=a.predictors,
        retrain_predictors=a.retrain_predictors,
        data_trajectories=a.data_trajectories,
        predictor_epochs=a.predictor_epochs,
        device=a.device,
    )


def sweep_run(a: argparse.Namespace) -> None:
    from comparisons.evaluate import check_trial_count

    req = request_from_args(a)
    check_device("--device", req.device)
    check_trial_count("--trials", req.trials)
    # a failed sweep keeps its folder: the same command again resumes it
    check_outputs([Output("--out", a.out, kind="dir", keep_partial=True)])
    run_sweep(req, a.out, address=a.address, cpus=a.cpus_per_run, max_retries=a.max_retries)


def report_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="a sweep folder (holding manifest.json)")


def report_run(a: argparse.Namespace) -> None:
    from comparisons.reports.sweep_report import write_report

    check_outputs([Output("dir", a.dir, kind="dir", exists=True)])
    for f in write_report(a.dir):
        print(f"wrote {f}")


class RayBackend:
    """Ray as the sweep's executor: a local Ray with the cores this process may use (its CPU affinity,
    as `taskset` or a cpuset sets it), or the cluster at `address` (a Ray already initialised in this
    process, e.g. by a test, is used as it is)."""

    def __init__(self, address: str | None = None, max_retries: int = 3):
        try:
            import ray
        except ImportError:
            raise ValueError(RAY_MISSING) from None
        from comparisons.orchestration.sweep import execute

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


@contextlib.contextmanager
def _folder_lock(out: Path):
    out.mkdir(parents=True, exist_ok=True)
    with open(out / ".lock", "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ValueError(f"another `slide sweep` is running in {out}; wait for it or stop it first") from None
        yield


def _error_line(e: BaseException) -> str:
    cause = getattr(e, "cause", None) or e  # a RayTaskError carries the task's own exception
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[0] if text else ''}"[:300]


def estimate_s(task: dict, runs: dict) -> float:
    """A task's expected wall time: the mean of finished tasks of its kind and method (or predictor),
    else a rough prior (training: the schedule at the shipped run's rate; see comparisons.orchestration.retrain)."""
    from comparisons.orchestration.retrain import FALLBACK_EPOCH_S, policy_rate

    group = task["id"].rsplit("-s", 1)[0] if task["kind"] in ("train", "eval") else task["id"]
    seen = [
        r["wall_time_s"]
        for k, r in runs.items()
        if r.get("status") == "done"
        and r.get("wall_time_s")
        and (k.rsplit("-s", 1)[0] if r.get("kind") in ("train", "eval") else k) == group
    ]
    if seen:
        return sum(seen) / len(seen)
    if task["kind"] == "train":
        c = task["config"]
        total = c["pretrain_robot_steps"] + c["pretrain_adversary_steps"] + c["alternate_steps"]
        return 10.0 + total / policy_rate(task["id"].split("/")[2].rsplit("-s", 1)[0])
    if task["kind"] == "eval":
        return 10.0 + 0.05 * task["params"]["trials"] * len(task["params"]["eval_seeds"])
    return 30.0 if task["kind"] == "data" else 100 * FALLBACK_EPOCH_S


def progress(tasks: list[dict], runs: dict, capacity: float, now: float) -> dict:
    """Counts of done / running / queued / failed and the estimated seconds left: the remaining
    CPU-seconds (running tasks less what they have run) over the cluster's CPUs."""
    counts = {s: sum(runs[t["id"]]["status"] == s for t in tasks) for s in ("done", "running", "queued", "failed")}
    left = 0.0
    for t in tasks:
        r = runs[t["id"]]
        if r["status"] in ("running", "queued"):
            ran = now - r["started_at"] if r["status"] == "running" and r.get("started_at") else 0.0
            left += max(estimate_s(t, runs) - ran, 0.0) * t["num_cpus"]
    return counts | {
        "total": len(tasks),
        "eta_s": round(left / max(capacity, 1.0), 1),
        "updated": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }


def _line(p: dict, elapsed: float) -> str:
    return (
        f"[sweep] {p['done']}/{p['total']} done, {p['running']} running, {p['queued']} queued, {p['failed']} failed; "
        f"about {p['eta_s'] / 60:.1f} min left ({elapsed / 60:.1f} min elapsed)"
    )


def run_sweep(
    req: Request,
    out: str | os.PathLike,
    address: str | None = None,
    cpus: int = 1,
    max_retries: int = 3,
    command: str | None = None,
    progress_every: float = 30.0,
    log=print,
    backend=None,
) -> dict:
    """Run (or finish) the sweep of `req` in `out`, write its report, and return the manifest. Raises
    ValueError naming the failed tasks (and their logs) if any failed; the rest still completes.
    `backend` replaces the RayBackend (anything with its methods; the tests use a synchronous one)."""
    from comparisons.orchestration.sweep import MANIFEST, is_done, open_manifest, plan, write_manifest

    out = Path(out)
    with _folder_lock(out):
        man = open_manifest(out, req)
        man["command"] = command or req.command(out)
        tasks = plan(req, out, cpus)
        runs = man["runs"]
        for t in tasks:
            r = runs.setdefault(t["id"], {"attempts": 0})
            r.update(kind=t["kind"], needs=t["needs"], status="done" if is_done(t) else "queued")
            r.setdefault("command", t["command"])
            if "config" in t:
                r["config"] = t["config"]
        session, t0 = uuid.uuid4().hex, time.time()
        if backend is None and any(runs[t["id"]]["status"] != "done" for t in tasks):
            backend = RayBackend(address, max_retries)
        capacity = backend.capacity() if backend else 1.0
        man["sessions"].append(
            sess := {
                "id": session,
                "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
                "address": address or "local",
                "cpus": capacity,
            }
        )
        pending: dict = {}
        last_print = 0.0
        try:
            while True:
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
                        r["attempts"] += 1
                for h in backend.wait(list(pending), timeout=2.0) if pending else []:
                    r = runs[pending.pop(h)]
                    try:
                        r.update(backend.result(h), status="done", error=None)
                    except Exception as e:  # the task's own error (its log says more), or its worker died too often
                        r.update(status="failed", error=_error_line(e))
                    changed = True
                changed |= _mark_running(tasks, runs, pending, out, session)
                now = time.time()
                if changed or now - last_print > progress_every or not pending:
                    man["progress"] = progress(tasks, runs, capacity, now)
                    sess["wall_time_s"] = round(now - t0, 1)
                    write_manifest(out, man)
                    log(_line(man["progress"], now - t0))
                    last_print = now
                if not pending and not any(
                    runs[t["id"]]["status"] == "queued"
                    and all(runs[n]["status"] in ("done", "failed") for n in t["needs"])
                    for t in tasks
                ):
                    break  # nothing running and nothing left that could start
        finally:
            if backend:
                backend.close()
    failed = [t["id"] for t in tasks if runs[t["id"]]["status"] == "failed"]
    if any(runs[t["id"]]["status"] == "done" for t in tasks if t["kind"] == "eval"):
        from comparisons.reports.sweep_report import write_report

        for f in write_report(out):
            log(f"wrote {f}")
    if failed:
        raise ValueError(
            f"{len(failed)} task(s) failed: {', '.join(failed[:5])}{' ...' if len(failed) > 5 else ''} "
            f"(see {out / MANIFEST} and the logs in {out / 'tasks'}); run the same command again to retry"
        )
    return man


def _mark_running(tasks: list[dict], runs: dict, pending: dict, out: Path, session: str) -> bool:
    """Submitted tasks that have started (their marker names this session) are running; True if any changed."""
    import json

    from comparisons.manifest import task_file

    changed = False
    for tid in pending.values():
        r = runs[tid]
        if r["status"] != "queued":
            continue
        try:
            info = json.loads(task_file(out, tid, ".started.json").read_text())
        except (OSError, ValueError):
            continue
        if info.get("session") == session:
            r.update(status="running", started_at=info["started"], host=info.get("host"))
            changed = True
    return changed
