"""`slide reproduce --retrain`: the whole pipeline from nothing, then the tables.

data -> marginal and CBP predictors -> Robust-RA, Marginal-RA and SLIDE -> the SLIDE filter's
threshold -> `slide reproduce`.
Each stage is a task of the same graph `slide sweep` runs (comparisons.orchestration.graph): a library
job (jobs.py) that records the command a user would type for it, run in its own process on this
machine (LocalBackend), at most `jobs` at a time, each as soon as what it needs is done. The
retrained predictors, policies and filter threshold replace the shipped ones (the tables read
those). Before anything runs, the plan is printed with an estimate of every stage and of the whole.
An interrupted retrain started again resumes the policy runs from their checkpoints.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from pathlib import Path
from typing import Any

from comparisons.calibrate_filter import DEFAULT_THRESHOLDS
from comparisons.orchestration.graph import LocalBackend, run_graph
from slide import paths, presets
from slide.config import DEFAULT_SCENE
from slide.threads import default_threads
from slide.train_predictor import TrainConfig

# Fallback rates (whole-run gradient steps per second, one thread, 2-core machine) for when no
# shipped meta.json records a measured one; each is the measured rate of an earlier run.
FALLBACK_STEPS_PER_S = {"robust-ra": 25.0, "marginal-ra": 14.0, "slide": 10.0}
FALLBACK_EPOCH_S = 30.0  # a predictor epoch of 378,000 points, likewise measured


def policy_rate(method: str) -> float:
    """Measured gradient steps per second of the shipped run, else the fallback."""
    meta = paths.policy_dir(method) / "meta.json"
    try:
        rate = float(json.loads(meta.read_text())["grad_steps_per_s"])
        return rate if rate > 0 else FALLBACK_STEPS_PER_S[method]
    except (OSError, KeyError, ValueError):
        return FALLBACK_STEPS_PER_S[method]


def predictor_epoch_s() -> float:
    """Measured seconds per epoch of the shipped CBP, else the fallback."""
    try:
        m = json.loads((paths.predictors_dir() / "cbp.meta.json").read_text())["metrics"]
        return float(m["wall_time_s"]) / int(m["epochs_run"])
    except (OSError, KeyError, ValueError, ZeroDivisionError):
        return FALLBACK_EPOCH_S


def _task(tid: str, job: str, params: dict, needs: list[str], estimate_s: float, command: str) -> dict:
    """A retrain stage. It has no outputs that would mark it done: a retrain makes everything again
    (a policy run resumes its checkpoint)."""
    return {
        "id": tid,
        "job": job,
        "kind": job,
        "params": params | {"command": command},
        "needs": needs,
        "outputs": [],
        "estimate_s": estimate_s,
        "command": command,
    }


def _filter_task() -> dict:
    """The SLIDE filter's threshold, calibrated on the retrained SLIDE policy (written beside it)."""
    thresholds = ",".join(f"{t:g}" for t in DEFAULT_THRESHOLDS)
    calibration = {"seeds": [1, 2], "trials": 1000, "thresholds": list(DEFAULT_THRESHOLDS), "tolerance": 0.005}
    command = f"slide calibrate-filter --seeds 1,2 --trials 1000 --thresholds {thresholds} --tolerance 0.005"
    report = "paper_results/slide_filter_calibration.md"
    params = calibration | {"filter_out": None, "out": report}
    return _task("slide-filter", "calibrate-filter", params, ["slide"], 120, f"{command} --overwrite-shipped")


def plan_stages(run_root: Path, data: Path) -> list[dict]:
    """The retrain's tasks, in an order where each follows what it needs (`cwd`, `out` and `num_cpus`
    are added by `retrain`)."""
    predictor_s = TrainConfig().epochs * predictor_epoch_s()  # each predictor stops at its epochs or earlier
    tasks = [
        _task(
            "data",
            "data",
            {"scene": DEFAULT_SCENE, "trajectories": 3000, "seed": 0, "out": str(data)},
            [],
            30,
            f"slide data --trajectories 3000 --seed 0 --out {data}",
        )
    ]
    for kind in ("marginal", "cbp"):
        out = paths.predictor_path(kind)
        tasks.append(
            _task(
                f"predictor-{kind}",
                "train-predictor",
                {"kind": kind, "data": str(data), "out": str(out), "scene": DEFAULT_SCENE, "epochs": None},
                ["data"],
                predictor_s,
                f"slide train-predictor --kind {kind} --data {data} --out {out} --overwrite-shipped",
            )
        )
    for method, needs in (("robust-ra", []), ("marginal-ra", ["predictor-marginal"]), ("slide", ["predictor-cbp"])):
        run_dir, out = run_root / method, paths.policy_dir(method)
        where = f"--run-dir {run_dir} --out {out} --overwrite-shipped"
        params: dict[str, Any] = {
            "method": method,
            "preset": None,
            "settings": {},
            "scene": DEFAULT_SCENE,
            "predictors": None,
        }
        task = _task(
            method,
            "train-policy",
            params | {"run_dir": str(run_dir), "out": str(out), "overwrite_shipped": True},
            needs,
            presets.preset(method).total_steps / policy_rate(method),
            f"slide train-policy --method {method} {where}",
        )
        task["resume_command"] = f"slide train-policy --method {method} --resume {where}"
        tasks.append(task)
    tasks.append(_filter_task())
    return tasks


def schedule(tasks: list[dict], jobs: int) -> dict[str, tuple[float, float]]:
    """(start, end) of each task, estimated, when tasks start in list order as soon as their
    needs are done and a job slot is free."""
    done: dict[str, tuple[float, float]] = {}
    running: list[tuple[float, str]] = []
    now, todo = 0.0, list(tasks)
    while todo:
        ready = [t for t in todo if all(n in done and done[n][1] <= now for n in t["needs"])]
        if ready and len(running) < jobs:
            t = ready[0]
            todo.remove(t)
            done[t["id"]] = (now, now + t["estimate_s"])
            running.append((now + t["estimate_s"], t["id"]))
            continue
        running.sort()
        now = running.pop(0)[0]
    return done


def tables_estimate(meta: Path = Path("paper_results/reproduce_meta.json")) -> str:
    """What the tables took the last time `slide reproduce` ran here (its reproduce_meta.json),
    not a constant: measured at 2.6-5.5 min against the 1 min this used to print."""
    import json

    try:
        rec = json.loads(meta.read_text())
        return (
            f"~{_fmt(float(rec['wall_time_s']))}, as the last reproduce at {rec['trials']} trials took on its machine"
        )
    except (OSError, ValueError, KeyError, TypeError):
        return "unknown until `slide reproduce` has run once"


def _fmt(seconds: float) -> str:
    return f"{seconds / 60:.0f} min" if seconds >= 90 else f"{seconds:.0f} s"


def retrain(jobs: int = 2, run_root: str = "runs/retrain", dry_run: bool = False, backend=None) -> dict[str, float]:
    """Run every stage (at most `jobs` at once; on `backend`, default `jobs` local processes, or e.g. a
    RayBackend); return the measured wall time of each."""
    if jobs <= 0:
        raise ValueError(f"jobs must be a positive integer, got {jobs}")
    root = Path(run_root)
    data = root / "data" / "train.pt"
    tasks = plan_stages(root, data)
    est = schedule(tasks, jobs)
    total = max(e for _, e in est.values())
    print(
        f"slide reproduce --retrain: {len(tasks)} stages, at most {jobs} at a time; estimated "
        f"{_fmt(total)} before the tables (the tables: {tables_estimate()}):"
    )
    for t in tasks:
        start, end = est[t["id"]]
        print(f"  {t['id']:<20} ~{_fmt(t['estimate_s']):>7}  (from ~{_fmt(start)})  {t['command']}")
    print(f"logs: {root}/tasks/<stage>.log", flush=True)
    if dry_run:
        return {}
    return run_stages(tasks, jobs, root, backend)


def run_stages(tasks: list[dict], jobs: int, root: Path, backend=None) -> dict[str, float]:
    """Run the tasks on `backend` (default: `jobs` local processes), each once its needs are done,
    with the cores shared among those that run at once; stop them all at the first failure, naming
    it and its log. Returns each task's wall time."""
    # one core each on 2 cores at the default 2 jobs
    per_task = int(os.environ.get("OMP_NUM_THREADS") or max(1, default_threads() // jobs))
    tasks = [t | {"cwd": os.getcwd(), "out": str(root), "num_cpus": min(per_task, jobs), "num_gpus": 0} for t in tasks]
    runs: dict[str, dict[str, Any]] = {t["id"]: {"status": "queued"} for t in tasks}
    t0, seen = time.perf_counter(), dict[str, str]()

    def report(pending: dict) -> None:
        for tid in pending.values():
            if tid not in seen:
                seen[tid] = "started"
                print(f"[{_fmt(time.perf_counter() - t0)}] started {tid}", flush=True)
        for tid, r in runs.items():
            if r["status"] == "done" and seen.get(tid) != "finished":
                seen[tid] = "finished"
                print(f"[{_fmt(time.perf_counter() - t0)}] finished {tid} in {_fmt(r['wall_time_s'])}", flush=True)

    try:
        run_graph(
            tasks, runs, backend or LocalBackend(jobs), uuid.uuid4().hex, report, stop_on_failure=True, poll_s=0.2
        )
    except RuntimeError as e:
        raise RuntimeError(
            f"stage {e}; see {root}/tasks/. Run `slide reproduce --retrain` again to resume the policy runs."
        ) from None
    return {tid: r["wall_time_s"] for tid, r in runs.items()}
