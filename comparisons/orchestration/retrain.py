"""`slide reproduce --retrain`: the whole pipeline from nothing, then the tables.

data -> marginal and CBP predictors -> Robust-RA, Marginal-RA and SLIDE -> the SLIDE filter's
threshold -> `slide reproduce`.
Each stage is the CLI command a user would type (so its checkpoint's meta records exactly that
command), run as a subprocess, at most `jobs` at a time, each as soon as what it needs exists.
Before anything runs, the plan is printed with an estimate of every stage and of the whole.
An interrupted retrain started again resumes the policy runs from their checkpoints.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from io import TextIOWrapper
from pathlib import Path

from slide import paths, presets
from slide.threads import default_threads
from slide.train_predictor import TrainConfig

# Fallback rates (whole-run gradient steps per second, one thread, 2-core machine) for when no
# shipped meta.json records a measured one; each is the measured rate of an earlier run.
FALLBACK_STEPS_PER_S = {"robust-ra": 25.0, "marginal-ra": 14.0, "slide": 10.0}
FALLBACK_EPOCH_S = 30.0  # a predictor epoch of 378,000 points, likewise measured


@dataclass
class Stage:
    name: str
    argv: list[str]
    needs: list[str] = field(default_factory=list)
    estimate_s: float = 60.0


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


def plan_stages(run_root: Path, data: Path) -> list[Stage]:
    slide = [sys.executable, "-m", "comparisons.cli"]
    predictor_s = TrainConfig().epochs * predictor_epoch_s()  # each predictor stops at its epochs or earlier
    stages = [
        Stage("data", slide + ["data", "--trajectories", "3000", "--seed", "0", "--out", str(data)], estimate_s=30)
    ]
    for kind in ("marginal", "cbp"):
        stages.append(
            Stage(
                f"predictor-{kind}",
                slide + ["train-predictor", "--kind", kind, "--data", str(data)],
                ["data"],
                predictor_s,
            )
        )
    for method, needs in (("robust-ra", []), ("marginal-ra", ["predictor-marginal"]), ("slide", ["predictor-cbp"])):
        run_dir = run_root / method
        # the retrain replaces the shipped policies (the tables read them): asked for explicitly
        argv = slide + [
            "train-policy",
            "--method",
            method,
            "--run-dir",
            str(run_dir),
            "--out",
            str(paths.policy_dir(method)),
            "--overwrite-shipped",
        ]
        if (run_dir / "checkpoint.pt").is_file():
            argv.append("--resume")
        stages.append(Stage(method, argv, needs, presets.preset(method).total_steps / policy_rate(method)))
    # it writes the chosen threshold beside the shipped SLIDE policy it calibrates: asked for explicitly
    stages.append(Stage("slide-filter", slide + ["calibrate-filter", "--overwrite-shipped"], ["slide"], 120))
    return stages


def schedule(stages: list[Stage], jobs: int) -> dict[str, tuple[float, float]]:
    """(start, end) of each stage, estimated, when stages start in list order as soon as their
    needs are done and a job slot is free."""
    done: dict[str, tuple[float, float]] = {}
    running: list[tuple[float, str]] = []
    now, todo = 0.0, list(stages)
    while todo:
        ready = [s for s in todo if all(n in done and done[n][1] <= now for n in s.needs)]
        if ready and len(running) < jobs:
            s = ready[0]
            todo.remove(s)
            done[s.name] = (now, now + s.estimate_s)
            running.append((now + s.estimate_s, s.name))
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


def retrain(jobs: int = 2, run_root: str = "runs/retrain", dry_run: bool = False) -> dict[str, float]:
    """Run every stage (at most `jobs` at once); return the measured wall time of each."""
    if jobs <= 0:
        raise ValueError(f"jobs must be a positive integer, got {jobs}")
    root = Path(run_root)
    data = root / "data" / "train.pt"
    stages = plan_stages(root, data)
    est = schedule(stages, jobs)
    total = max(e for _, e in est.values())
    print(
        f"slide reproduce --retrain: {len(stages)} stages, at most {jobs} at a time; estimated "
        f"{_fmt(total)} before the tables (the tables: {tables_estimate()}):"
    )
    for s in stages:
        start, end = est[s.name]
        print(f"  {s.name:<20} ~{_fmt(s.estimate_s):>7}  (from ~{_fmt(start)})  {' '.join(s.argv[3:])}")
    print(f"logs: {root}/logs/<stage>.log", flush=True)
    if dry_run:
        return {}
    return run_stages(stages, jobs, root / "logs")


def run_stages(stages: list[Stage], jobs: int, log_dir: Path) -> dict[str, float]:
    """Run the stages as subprocesses, at most `jobs` at once, each once its needs are done;
    stop them all at the first failure, naming it and its log."""
    log_dir.mkdir(parents=True, exist_ok=True)
    # the cores shared among the stages that run at once (one each on 2 cores at the default 2 jobs)
    per_stage = os.environ.get("OMP_NUM_THREADS") or str(max(1, default_threads() // jobs))
    env = dict(os.environ, OMP_NUM_THREADS=per_stage)
    running: dict[str, tuple[subprocess.Popen, float, TextIOWrapper]] = {}  # name -> (process, start, log)
    pending, finished = list(stages), {}
    t0 = time.perf_counter()
    while pending or running:
        for s in [s for s in pending if all(n in finished for n in s.needs)][: max(0, jobs - len(running))]:
            pending.remove(s)
            log = open(log_dir / f"{s.name}.log", "w")
            running[s.name] = (
                subprocess.Popen(s.argv, stdout=log, stderr=subprocess.STDOUT, env=env),
                time.perf_counter(),
                log,
            )
            print(f"[{_fmt(time.perf_counter() - t0)}] started {s.name}", flush=True)
        time.sleep(0.2)  # poll the running stages
        for name, (proc, t_start, log) in list(running.items()):
            if proc.poll() is None:
                continue
            log.close()
            del running[name]
            if proc.returncode != 0:
                for other, _, other_log in running.values():
                    other.terminate()
                    other_log.close()
                raise RuntimeError(
                    f"stage {name} failed (exit {proc.returncode}); see {log_dir}/{name}.log. "
                    f"Run `slide reproduce --retrain` again to resume the policy runs."
                )
            finished[name] = round(time.perf_counter() - t_start, 1)
            print(f"[{_fmt(time.perf_counter() - t0)}] finished {name} in {_fmt(finished[name])}", flush=True)
    return finished
