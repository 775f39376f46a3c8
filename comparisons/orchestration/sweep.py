"""`slide sweep`: every method of a request at every training seed on every scene, evaluated, aggregated.

A sweep is a task graph (comparisons.orchestration.graph) of library jobs (jobs.py):

    data/SCENE, predictor/SCENE/KIND    the scene's interaction data and predictors, once per scene,
                                        only where no trained ones are given (see `plan`)
    train/SCENE/METHOD-sSEED            a policy trained (resumed where its checkpoint exists)
    eval/SCENE/METHOD-sSEED             the export against the human at each eval seed, per trial

then its report (comparisons.reports.sweep_report). A task is done when its outputs exist;
everything it writes is written atomically, and a training task resumes its checkpoint, so
re-running a sweep (or Ray retrying a task whose worker died) repeats no finished work. The folder
keeps one `manifest.json` (comparisons.manifest): the request, and per task its status, command,
commit, config and wall time. A different request into the same folder is refused, naming the
difference. Paths inside a task are relative to the directory the sweep was started from (`cwd`),
which on a cluster must be a folder every node shares.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import time
import uuid
from pathlib import Path
from typing import Any

from comparisons.manifest import MANIFEST, SCHEMA, read_manifest, run_folder, task_file, write_manifest
from comparisons.orchestration.graph import RayBackend, is_done, run_graph
from comparisons.orchestration.request import PREDICTOR_FOR, Request, command_text, setting_text
from slide.config import DEFAULT_SCENE
from slide.reach_avoid.config_io import config_from_dict

__all__ = ["plan", "open_manifest", "progress", "estimate_s", "run_sweep"]


def _slide(*parts) -> str:
    return command_text(["slide", *parts])


def _predictor_tasks(req: Request, out: Path, scene: str, base: dict) -> tuple[str | None, dict, list[dict]]:
    """The scene's predictors folder, the predictor task of each kind its methods need, and the tasks
    that make them: `--predictors DIR` if given; the shipped ones for the default scene; else data
    and the predictors trained once into OUT/predictors/SCENE, shared by the scene's belief runs."""
    kinds = sorted({PREDICTOR_FOR[m] for m in req.methods if m in PREDICTOR_FOR})
    if not kinds or req.predictors is not None:
        return (req.predictors if kinds else None), {}, []
    if scene == DEFAULT_SCENE and not req.retrain_predictors:
        return None, {}, []
    folder = out / "predictors" / scene
    data = folder / "train.pt"
    n, cpus = req.data_trajectories, base["num_cpus"]
    tasks: list[dict[str, Any]] = [
        base
        | {
            "id": f"data/{scene}",
            "job": "data",
            "kind": "data",
            "needs": [],
            "outputs": [str(data)],
            "params": {"scene": scene, "trajectories": n, "seed": 0, "out": str(data)},
            "command": _slide("data", "--trajectories", n, "--seed", 0, "--scene", scene, "--out", data),
        }
    ]
    ids = {}
    for k in kinds:
        ids[k] = f"predictor/{scene}/{k}"
        pt = folder / f"{k}.pt"
        args = ("--kind", k, "--data", data, "--out", pt, "--scene", scene, "--epochs", req.predictor_epochs)
        tasks.append(
            base
            | {
                "id": ids[k],
                "job": "train-predictor",
                "kind": "predictor",
                "needs": [f"data/{scene}"],
                "outputs": [str(pt), str(folder / f"{k}.meta.json")],
                "params": {
                    "kind": k,
                    "data": str(data),
                    "out": str(pt),
                    "scene": scene,
                    "epochs": req.predictor_epochs,
                },
                "command": _slide("train-predictor", *args, "--threads", cpus),
            }
        )
    for t in tasks:
        t["params"]["command"] = t["command"]
    return str(folder), ids, tasks


def _train_task(req: Request, base: dict, scene: str, method: str, seed: int, pred_dir: str | None) -> dict:
    folder = run_folder(Path(base["out"]), scene, method, seed)
    run, export = folder / "run", folder / "export"
    predictors = pred_dir if method in PREDICTOR_FOR else None
    game = ["--scene", scene] + (["--predictors", predictors] if predictors else [])
    sets = [x for k, v in sorted(req.settings.items()) for x in ("--set", f"{k}={setting_text(v)}")]
    sets += ["--set", f"device={req.device}"] if req.device != "cpu" else []
    where = ["--run-dir", run, "--out", export]
    return base | {
        "id": f"train/{scene}/{method}-s{seed}",
        "job": "train-policy",
        "kind": "train",
        "outputs": [str(export / "meta.json")],
        "params": {
            "method": method,
            "preset": req.preset,
            "settings": req.settings | {"seed": seed, "device": req.device},
            "scene": scene,
            "predictors": predictors,
            "run_dir": str(run),
            "out": str(export),
        },
        "command": _slide(
            "train-policy", "--method", method, "--preset", req.preset, *sets, "--seed", seed, *game, *where
        ),
        "resume_command": _slide("train-policy", "--method", method, *game, "--resume", *where),
        "checkpoint": str(run / "checkpoint.pt"),
        "num_gpus": 1 if req.device == "cuda" else 0,
        "config": req.solver_config(seed).to_dict(),
    }


def _eval_task(req: Request, base: dict, train: dict) -> dict:
    p = train["params"]
    scene, method, export = p["scene"], p["method"], p["out"]
    files = [str(Path(export).parent / f"eval-s{e}.json") for e in req.eval_seeds]
    per_seed = [
        ("evaluate", "--scene", scene, "--methods", method, "--human", req.human, "--trials", req.trials)
        + ("--seed", e, "--policy-dir", f"{method}={export}")
        for e in req.eval_seeds
    ]
    return base | {
        "id": train["id"].replace("train/", "eval/", 1),
        "job": "evaluate",
        "kind": "eval",
        "needs": [train["id"]],
        "outputs": files,
        # the per-trial records hold what these commands print, and each trial's outcome
        "command": " && ".join(_slide(*c) for c in per_seed),
        "params": {
            "scene": scene,
            "method": method,
            "export": export,
            "human": req.human,
            "trials": req.trials,
            "eval_seeds": list(req.eval_seeds),
            "files": files,
        },
        # a policy trained on cuda loads onto cuda (its config's device)
        "num_gpus": 1 if req.device == "cuda" else 0,
    }


def plan(req: Request, out: str | os.PathLike, cpus: int = 1) -> list[dict]:
    """Every task of the request, in an order where a task follows what it needs. `cpus` is each
    task's num_cpus (and its thread count); a training task on cuda asks for one GPU."""
    out = Path(out)
    base = {"num_cpus": cpus, "num_gpus": 0, "cwd": str(Path.cwd()), "out": str(out)}
    tasks: list[dict] = []
    for scene in req.scenes:
        pred_dir, pred_ids, pred_tasks = _predictor_tasks(req, out, scene, base)
        tasks += pred_tasks
        for method in req.methods:
            needs = [pred_ids[PREDICTOR_FOR[method]]] if method in PREDICTOR_FOR and pred_ids else []
            for seed in req.seeds:
                train = _train_task(req, base, scene, method, seed, pred_dir) | {"needs": needs}
                tasks += [train, _eval_task(req, base, train)]
    return tasks


# --- the manifest ---
def open_manifest(out: Path, req: Request) -> dict:
    """The folder's manifest, created for `req` if there is none; refuses one made for another request."""
    path = out / MANIFEST
    if not path.is_file():
        return {
            "schema": SCHEMA,
            "request": req.to_dict(),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "sessions": [],
            "runs": {},
            "progress": {},
        }
    man = read_manifest(path)
    old, new = man.get("request", {}), req.to_dict()
    diff = [f"{k}: {old.get(k)!r} there, {new[k]!r} now" for k in new if old.get(k) != new[k]]
    if diff:
        raise ValueError(
            f"{out} holds a sweep of another request ({'; '.join(diff)}); repeat its own command "
            f"(`{man.get('command', 'see its manifest.json')}`) or choose another --out"
        )
    return man


# --- progress ---
def estimate_s(task: dict, runs: dict) -> float:
    """A task's expected wall time: the mean of finished tasks of its kind and method (or predictor),
    else a rough prior (training: the schedule at the shipped run's rate; see comparisons.orchestration.retrain)."""
    from comparisons.orchestration.retrain import FALLBACK_EPOCH_S, policy_rate

    def group(tid: str, kind: str | None) -> str:
        return tid.rsplit("-s", 1)[0] if kind in ("train", "eval") else tid

    mine = group(task["id"], task["kind"])
    seen = [
        r["wall_time_s"]
        for k, r in runs.items()
        if r.get("status") == "done" and r.get("wall_time_s") and group(k, r.get("kind")) == mine
    ]
    if seen:
        return sum(seen) / len(seen)
    if task["kind"] == "train":
        total = config_from_dict(task["config"]).total_steps
        return 10.0 + total / policy_rate(task["params"]["method"])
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


def _mark_running(runs: dict, pending: dict, out: Path, session: str) -> bool:
    """Submitted tasks that have started (their marker names this session) are running; True if any changed."""
    import json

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


# --- the run ---
@contextlib.contextmanager
def _folder_lock(out: Path):
    out.mkdir(parents=True, exist_ok=True)
    with open(out / ".lock", "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ValueError(f"another `slide sweep` is running in {out}; wait for it or stop it first") from None
        yield


def _queue(man: dict, tasks: list[dict]) -> None:
    """Each task's record in the manifest: done if its outputs exist, else queued."""
    for t in tasks:
        r = man["runs"].setdefault(t["id"], {"attempts": 0})
        r.update(kind=t["kind"], needs=t["needs"], status="done" if is_done(t) else "queued")
        r.setdefault("command", t["command"])
        if "config" in t:
            r["config"] = t["config"]


def _finish(out: Path, tasks: list[dict], runs: dict, log) -> None:
    """The report (where any evaluation is done), then an error naming the failed tasks, if any."""
    if any(runs[t["id"]]["status"] == "done" for t in tasks if t["kind"] == "eval"):
        from comparisons.reports.sweep_report import write_report

        for f in write_report(out):
            log(f"wrote {f}")
    failed = [t["id"] for t in tasks if runs[t["id"]]["status"] == "failed"]
    if failed:
        raise ValueError(
            f"{len(failed)} task(s) failed: {', '.join(failed[:5])}{' ...' if len(failed) > 5 else ''} "
            f"(see {out / MANIFEST} and the logs in {out / 'tasks'}); run the same command again to retry"
        )


def run_sweep(
    req: Request,
    out: str | os.PathLike,
    cpus: int = 1,
    backend=None,
    command: str | None = None,
    progress_every: float = 30.0,
    log=print,
) -> dict:
    """Run (or finish) the sweep of `req` in `out` on `backend`, write its report, and return the
    manifest. `backend` is a backend (comparisons.orchestration.graph) or a function that makes one,
    called only when a task is left to run (default RayBackend: a local Ray). Raises ValueError naming
    the failed tasks (and their logs) if any failed; the rest still completes."""
    out = Path(out)
    with _folder_lock(out):
        man = open_manifest(out, req)
        man["command"] = command or req.command(out)
        tasks = plan(req, out, cpus)
        _queue(man, tasks)
        runs = man["runs"]
        session, t0 = uuid.uuid4().hex, time.time()
        if not any(runs[t["id"]]["status"] != "done" for t in tasks):
            backend = None
        elif not hasattr(backend, "submit"):
            backend = (backend or RayBackend)()
        capacity = backend.capacity() if backend else 1.0
        sess = {"id": session, "started": time.strftime("%Y-%m-%dT%H:%M:%S"), "cpus": capacity}
        man["sessions"].append(sess | {"backend": type(backend).__name__ if backend else "none"})
        last: dict[str, Any] = {"print": 0.0, "status": None}

        def on_change(pending: dict) -> None:
            _mark_running(runs, pending, out, session)
            now, status = time.time(), [r["status"] for r in runs.values()]
            if status != last["status"] or now - last["print"] > progress_every or not pending:
                man["progress"] = progress(tasks, runs, capacity, now)
                man["sessions"][-1]["wall_time_s"] = round(now - t0, 1)
                write_manifest(out, man)
                log(_line(man["progress"], now - t0))
                last.update(print=now, status=status)

        try:
            if backend:
                run_graph(tasks, runs, backend, session, on_change)
            else:
                on_change({})
        finally:
            if backend:
                backend.close()
    _finish(out, tasks, runs, log)
    return man
