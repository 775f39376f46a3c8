"""`slide sweep`'s pipeline: the request, its plan of tasks, the manifest, and what one task does.

A sweep trains every method of a request at every training seed on every scene, evaluates each
policy at the evaluation seeds, and aggregates them (comparisons.reports.sweep_report). It is a list of
tasks, each a plain dict (so Ray or any executor can ship it to a worker):

    data/SCENE, predictor/SCENE/KIND    the scene's interaction data and predictors, once per scene,
                                        only where no trained ones are given (see `plan`)
    train/SCENE/METHOD-sSEED            `slide train-policy ...` (in the worker's process)
    eval/SCENE/METHOD-sSEED             the export against the human at each eval seed, per trial

A task is done when its outputs exist; everything it writes is written atomically, and a training
task finds its checkpoint and resumes it (`--resume`), so re-running a sweep (or Ray retrying a task
whose worker died) repeats no finished work. The folder keeps one `manifest.json`: the request, and
per task its status, command, commit, config and wall time. A different request into the same
folder is refused, naming the difference. Paths inside a task are relative to the directory the
sweep was started from (`cwd`), which on a cluster must be a folder every node shares.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import socket
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from comparisons.manifest import MANIFEST, SCHEMA, read_manifest, run_folder, task_file, write_manifest
from slide import presets
from slide.config import DEFAULT_SCENE, SCENES
from slide.io import atomic_write_json, git_commit, undefined_as_null
from slide.policy_io import POLICY_METHODS

__all__ = [
    "Request",
    "parse_seeds",
    "parse_list",
    "plan",
    "is_done",
    "execute",
    "open_manifest",
    "write_manifest",
    "MANIFEST",
    "read_manifest",
    "task_file",
]

PREDICTOR_FOR = {"marginal-ra": "marginal", "slide": "cbp"}  # robust-ra needs none


MAX_SEEDS = 10_000  # seeds one list may hold (a typo such as 0-10000000000 is refused, not expanded)


def parse_seeds(text: str, flag: str = "--seeds") -> tuple[int, ...]:
    """'0-4' -> (0, 1, 2, 3, 4); '1,2' -> (1, 2); '0-2,7' -> (0, 1, 2, 7). Seeds lie in [0, 2**63 - 1],
    listed once, at most MAX_SEEDS of them."""
    from slide.checks import SEED_MAX

    seeds: list[int] = []
    for part in (p.strip() for p in str(text).split(",")):
        lo, dash, hi = part.partition("-")
        try:
            a, b = (int(lo), int(hi)) if dash else (int(part), int(part))
        except ValueError:
            raise ValueError(f"{flag} {text!r}: expected seeds like 0-4 or 1,2 (non-negative integers)") from None
        if a > b:
            raise ValueError(f"{flag} {text!r}: the range {part} goes down; write it as {b}-{a}")
        if b > SEED_MAX:
            raise ValueError(f"{flag} {text!r}: a seed must lie in [0, 2**63 - 1], got {b}")
        if len(seeds) + b - a + 1 > MAX_SEEDS:
            raise ValueError(f"{flag} {text!r} lists more than {MAX_SEEDS} seeds")
        seeds += range(a, b + 1)
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"{flag} {text!r} lists a seed twice")
    return tuple(seeds)


def parse_list(text: str, allowed: tuple[str, ...] | list[str], flag: str) -> tuple[str, ...]:
    """'a,b' -> ('a', 'b'), each one of `allowed`, none twice."""
    names = tuple(s.strip() for s in str(text).split(",") if s.strip())
    if not names:
        raise ValueError(f"{flag} is empty; choose from {', '.join(allowed)}")
    bad = [n for n in names if n not in allowed]
    if bad:
        raise ValueError(f"{flag}: unknown {', '.join(map(repr, bad))}; choose from {', '.join(allowed)}")
    if len(set(names)) != len(names):
        raise ValueError(f"{flag} {text!r} names one twice")
    return names


@dataclass(frozen=True)
class Request:
    """What a sweep was asked for: everything that changes its results (not where or how it runs)."""

    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    scenes: tuple[str, ...] = (DEFAULT_SCENE,)
    preset: str = "paper"
    settings: dict = field(default_factory=dict)  # SolverConfig fields, parsed (slide.presets.parse_settings)
    eval_seeds: tuple[int, ...] = (1, 2)
    trials: int = 1000
    human: str = "influenceable"
    predictors: str | None = None  # a trained predictors folder (one scene only)
    retrain_predictors: bool = False
    data_trajectories: int = 3000
    predictor_epochs: int = 30  # slide.train_predictor.TrainConfig's default
    device: str = "cpu"

    def __post_init__(self) -> None:
        parse_list(",".join(self.methods), POLICY_METHODS, "--methods")
        parse_list(",".join(self.scenes), tuple(SCENES), "--scene")
        if not self.seeds or not self.eval_seeds or min(self.seeds + self.eval_seeds) < 0:
            raise ValueError("--seeds and --eval-seeds need at least one non-negative seed each")
        if min(self.trials, self.data_trajectories, self.predictor_epochs) <= 0:
            raise ValueError(
                f"--trials, --data-trajectories and --predictor-epochs must be positive, got "
                f"{self.trials}, {self.data_trajectories}, {self.predictor_epochs}"
            )
        if self.device not in ("cpu", "cuda"):
            raise ValueError(f"--device {self.device!r}: choose cpu or cuda")
        if "seed" in self.settings or "device" in self.settings:
            raise ValueError("--set seed=/device=: the sweep sets them (use --seeds and --device)")
        from slide.humans import check_human_kind

        check_human_kind(self.human)
        presets.solver_config(self.preset, None, self.settings)  # an unknown preset or a bad --set fails here
        if self.predictors is not None:
            if self.retrain_predictors or len(self.scenes) != 1:
                raise ValueError(
                    "--predictors gives one scene's trained predictors: pass one --scene and no --retrain-predictors"
                )
            missing = [
                k
                for m in self.methods
                if (k := PREDICTOR_FOR.get(m)) and not (Path(self.predictors) / f"{k}.pt").is_file()
            ]
            if missing:
                raise FileNotFoundError(f"--predictors {self.predictors} lacks {', '.join(f'{k}.pt' for k in missing)}")

    def to_dict(self) -> dict:
        """The request as the manifest keeps it (JSON types; what a later run into the folder must match)."""
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()} | {
            "settings": dict(sorted(self.settings.items()))
        }

    def command(self, out: str | os.PathLike) -> str:
        """The `slide sweep` command line of this request into `out`."""
        d = Request(self.methods, self.seeds)
        parts = [
            "slide",
            "sweep",
            "--methods",
            ",".join(self.methods),
            "--seeds",
            ",".join(map(str, self.seeds)),
            "--scene",
            ",".join(self.scenes),
            "--preset",
            self.preset,
            *[x for k, v in sorted(self.settings.items()) for x in ("--set", f"{k}={_text(v)}")],
            "--eval-seeds",
            ",".join(map(str, self.eval_seeds)),
            "--trials",
            str(self.trials),
            "--human",
            self.human,
        ]
        parts += ["--predictors", self.predictors] if self.predictors else []
        parts += ["--retrain-predictors"] if self.retrain_predictors else []
        if self.data_trajectories != d.data_trajectories:
            parts += ["--data-trajectories", str(self.data_trajectories)]
        if self.predictor_epochs != d.predictor_epochs:
            parts += ["--predictor-epochs", str(self.predictor_epochs)]
        parts += ["--device", self.device] if self.device != d.device else []
        return _command([*parts, "--out", str(out)])

    def solver_config(self, seed: int):
        """The SolverConfig of the run at training seed `seed` (preset, then --set, then seed and device)."""
        return presets.solver_config(self.preset, None, self.settings | {"seed": seed, "device": self.device})


def _cli(*parts) -> list[str]:
    return ["slide", *map(str, parts)]


def _command(argv: list[str]) -> str:
    return " ".join(shlex.quote(a) for a in argv)


def plan(req: Request, out: str | os.PathLike, cpus: int = 1) -> list[dict]:
    """Every task of the request, in an order where a task follows what it needs.

    Predictors: `--predictors DIR` if given; else the shipped ones for the default scene; else (another
    scene, or `retrain_predictors`) data and the needed predictors are trained once per scene into
    OUT/predictors/SCENE and shared by every belief run of that scene. `cpus` is each task's num_cpus
    (and its thread count); a training task on cuda asks for one GPU."""
    out = Path(out)
    tasks: list[dict] = []
    base = {"num_cpus": cpus, "num_gpus": 0, "cwd": str(Path.cwd()), "out": str(out)}
    for scene in req.scenes:
        kinds = sorted({PREDICTOR_FOR[m] for m in req.methods if m in PREDICTOR_FOR})
        pred_dir, pred_tasks = None, {}
        if kinds and req.predictors is not None:
            pred_dir = req.predictors
        elif kinds and (scene != DEFAULT_SCENE or req.retrain_predictors):
            folder = out / "predictors" / scene
            pred_dir, data = str(folder), folder / "train.pt"
            tasks.append(
                base
                | {
                    "id": f"data/{scene}",
                    "kind": "data",
                    "needs": [],
                    "outputs": [str(data)],
                    "argv": _cli(
                        "data", "--trajectories", req.data_trajectories, "--seed", 0, "--scene", scene, "--out", data
                    ),
                }
            )
            for k in kinds:
                pred_tasks[k] = f"predictor/{scene}/{k}"
                tasks.append(
                    base
                    | {
                        "id": pred_tasks[k],
                        "kind": "predictor",
                        "needs": [f"data/{scene}"],
                        "outputs": [str(folder / f"{k}.pt"), str(folder / f"{k}.meta.json")],
                        "argv": _cli(
                            "train-predictor",
                            "--kind",
                            k,
                            "--data",
                            data,
                            "--out",
                            folder / f"{k}.pt",
                            "--scene",
                            scene,
                            "--epochs",
                            req.predictor_epochs,
                            "--threads",
                            cpus,
                        ),
                    }
                )
        for method in req.methods:
            for seed in req.seeds:
                folder = run_folder(out, scene, method, seed)
                run, export = folder / "run", folder / "export"
                game = ["--scene", scene] + (["--predictors", pred_dir] if method in PREDICTOR_FOR and pred_dir else [])
                cfg = req.solver_config(seed)
                argv = _cli(
                    "train-policy",
                    "--method",
                    method,
                    "--preset",
                    req.preset,
                    *[x for k, v in sorted(req.settings.items()) for x in ("--set", f"{k}={_text(v)}")],
                    *(["--set", f"device={req.device}"] if req.device != "cpu" else []),
                    "--seed",
                    seed,
                    *game,
                    "--run-dir",
                    run,
                    "--out",
                    export,
                )
                needs = [pred_tasks[PREDICTOR_FOR[method]]] if method in PREDICTOR_FOR and pred_tasks else []
                train_id = f"train/{scene}/{method}-s{seed}"
                tasks.append(
                    base
                    | {
                        "id": train_id,
                        "kind": "train",
                        "needs": needs,
                        "outputs": [str(export / "meta.json")],
                        "argv": argv,
                        "checkpoint": str(run / "checkpoint.pt"),
                        "resume_argv": _cli(
                            "train-policy", "--method", method, *game, "--resume", "--run-dir", run, "--out", export
                        ),
                        "num_gpus": 1 if req.device == "cuda" else 0,
                        "config": asdict(cfg),
                    }
                )
                evals = [str(folder / f"eval-s{e}.json") for e in req.eval_seeds]
                tasks.append(
                    base
                    | {
                        "id": f"eval/{scene}/{method}-s{seed}",
                        "kind": "eval",
                        "needs": [train_id],
                        "outputs": evals,
                        # the per-trial records hold what these commands print, and each trial's outcome
                        "argv": [],
                        "command": " && ".join(
                            _command(
                                _cli(
                                    "evaluate",
                                    "--scene",
                                    scene,
                                    "--methods",
                                    method,
                                    "--human",
                                    req.human,
                                    "--trials",
                                    req.trials,
                                    "--seed",
                                    e,
                                    "--policy-dir",
                                    f"{method}={export}",
                                )
                            )
                            for e in req.eval_seeds
                        ),
                        "params": {
                            "scene": scene,
                            "method": method,
                            "export": str(export),
                            "human": req.human,
                            "trials": req.trials,
                            "eval_seeds": list(req.eval_seeds),
                            "files": evals,
                        },
                        # a policy trained on cuda loads onto cuda (its config's device)
                        "num_gpus": 1 if req.device == "cuda" else 0,
                    }
                )
    for t in tasks:
        t.setdefault("command", _command(t["argv"]))
    return tasks


def _text(v) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else str(v)


def is_done(task: dict) -> bool:
    """A task is done when all its outputs exist (each is written atomically, the last one last)."""
    return all(Path(p).is_file() for p in task["outputs"])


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


# --- one task, in a worker ---
def _run_command(argv: list[str]) -> None:
    """A `slide` command line run in this process (as `slide` would, without importing comparisons.cli)."""
    from comparisons.cli import policies as cmd_policies
    from comparisons.cli import predictors as cmd_predictors

    table = {
        "train-policy": (cmd_policies.add_args, cmd_policies.run),
        "data": (cmd_predictors.data_args, cmd_predictors.data_run),
        "train-predictor": (cmd_predictors.train_args, cmd_predictors.train_run),
    }
    add, run = table[argv[1]]
    p = argparse.ArgumentParser(prog=f"slide {argv[1]}")
    add(p)
    run(p.parse_args(argv[2:]))


def _evaluate(prm: dict) -> None:
    """Each eval seed's trials of one export, per trial (for the report's paired differences)."""
    from comparisons.reports.tables import evaluate_methods
    from slide.config import scene_config
    from slide.scene import Scene

    scene = Scene(scene_config(prm["scene"]))
    m = prm["method"]
    for seed, path in zip(prm["eval_seeds"], prm["files"]):
        if Path(path).is_file():
            continue
        results, outcomes = evaluate_methods(
            [m], prm["human"], prm["trials"], seed, scene, progress=False, policy_dirs={m: prm["export"]}
        )
        o = outcomes[m]
        rec = {
            "method": m,
            "scene": prm["scene"],
            "human": prm["human"],
            "eval_seed": seed,
            "trials": prm["trials"],
            "dt": scene.config.dt,
            "summary": results["methods"][m],
            "collision": o.collision.astype(int).tolist(),
            "completion": o.completion.astype(int).tolist(),
            "end_step": o.end_step.astype(int).tolist(),
        }
        atomic_write_json(path, undefined_as_null(rec), indent=None, sort_keys=True)  # no completion: null time


def execute(task: dict, session: str = "") -> dict:
    """Run one task here (a Ray worker, or any process) and return {wall_time_s, commit, command, host}.

    It works in the sweep's directory with `num_cpus` threads (OMP_NUM_THREADS and torch's), marks
    itself started (for the progress line), logs to OUT/tasks/<id>.log, and resumes a training run
    whose checkpoint exists, so a retried task continues where its killed worker stopped."""
    import torch

    t0 = time.time()
    if os.path.isdir(task["cwd"]):
        os.chdir(task["cwd"])
    threads = max(1, int(task["num_cpus"]))
    os.environ["OMP_NUM_THREADS"] = str(threads)
    torch.set_num_threads(threads)
    out = Path(task["out"])
    info = {"session": session, "host": socket.gethostname(), "pid": os.getpid(), "started": t0}
    atomic_write_json(task_file(out, task["id"], ".started.json"), info, indent=None)
    argv = task["argv"]
    if task["kind"] == "train" and Path(task["checkpoint"]).is_file():
        argv = task["resume_argv"]
    command = _command(argv) if argv else task["command"]  # a training run's own: fresh or --resume
    if not is_done(task):
        log = task_file(out, task["id"], ".log")
        with open(log, "a") as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
            print(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} {command}", flush=True)
            if task["kind"] == "eval":
                _evaluate(task["params"])
            else:
                _run_command(argv)
    return {"wall_time_s": round(time.time() - t0, 1), "commit": git_commit(), "host": info["host"], "command": command}
