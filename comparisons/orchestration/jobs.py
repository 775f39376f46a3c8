"""The jobs a task graph runs: each a library call that takes one JSON-able dict of parameters.

A task (see `graph`) names its job and carries its parameters, so any executor (a local process, a
Ray worker on another machine) can ship it and run it; no command line is parsed on the way. Each
job writes what it makes atomically and records the command a user would type to make the same
thing (`params["command"]`, or the one the trainer builds itself), so an artefact made by a sweep or
a retrain carries the same provenance as one made by hand.

    data             slide.data: interaction rollouts of a scene's simulated humans
    train-predictor  slide.train_predictor: a marginal or conditional (CBP) predictor
    train-policy     slide.train_policy: a reach-avoid policy, resumed where its checkpoint exists
    evaluate         the closed loop of one export at several seeds, kept per trial
    calibrate-filter the SLIDE value filter's threshold, and its Markdown report

A job outside this table is named `module:function` (a function of one dict, importable where the
task runs).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path

from slide.io import atomic_write_json, undefined_as_null

__all__ = ["JOBS", "resolve_job", "make_data", "train_predictor", "train_policy", "evaluate", "calibrate_filter"]


def make_data(p: dict) -> None:
    """params: scene, trajectories, seed, out, command."""
    from slide.config import scene_config
    from slide.data import DataConfig, generate_interactions, save_dataset
    from slide.scene import Scene

    data = generate_interactions(
        Scene(scene_config(p["scene"])), DataConfig(trajectories=p["trajectories"], seed=p["seed"]), progress=False
    )
    data["command"] = p["command"]
    save_dataset(data, p["out"])


def train_predictor(p: dict) -> None:
    """params: kind, data, out, scene, epochs, command."""
    from slide.config import scene_config
    from slide.scene import Scene
    from slide.train_predictor import TrainConfig, train_from_file

    cfg = TrainConfig(epochs=p["epochs"]) if p.get("epochs") is not None else TrainConfig()
    scene = Scene(scene_config(p["scene"]))
    train_from_file(p["data"], p["kind"], p["out"], cfg, scene=scene, progress=False, command=p["command"])


def resumes(p: dict) -> bool:
    """Whether a train-policy job continues a run (its checkpoint exists) rather than starting one."""
    return (Path(p["run_dir"]) / "checkpoint.pt").is_file()


def train_policy(p: dict) -> None:
    """params: method, preset (None: the method's), settings (SolverConfig fields, seed and device
    included), scene, predictors (None: the shipped ones), run_dir, out, overwrite_shipped. A run whose
    checkpoint exists is resumed with its own config."""
    from slide import presets
    from slide.config import scene_config
    from slide.train_policy import TrainRun
    from slide.train_policy import train_policy as train

    resume = resumes(p)
    config = None
    if not resume:
        config = presets.solver_config(p["preset"] or presets.method_preset(p["method"]), None, dict(p["settings"]))
    train(
        TrainRun(
            p["method"],
            p["run_dir"],
            p["out"],
            resume=resume,
            preset=None if resume else p["preset"],
            config=config,
            scene_config=scene_config(p["scene"]),
            predictor_dir=p.get("predictors"),
            overwrite_shipped=bool(p.get("overwrite_shipped", False)),
        )
    )


def evaluate(p: dict) -> None:
    """Each eval seed's trials of one export, per trial (for a report's paired differences); params:
    scene, method, export, human, trials, eval_seeds, files (one per seed; an existing one is kept)."""
    from comparisons.reports.tables import evaluate_methods
    from slide.config import scene_config
    from slide.scene import Scene

    scene = Scene(scene_config(p["scene"]))
    m = p["method"]
    for seed, path in zip(p["eval_seeds"], p["files"], strict=True):
        if Path(path).is_file():
            continue
        results, outcomes = evaluate_methods(
            [m], p["human"], p["trials"], seed, scene, progress=False, policy_dirs={m: p["export"]}
        )
        o = outcomes[m]
        rec = {
            "method": m,
            "scene": p["scene"],
            "human": p["human"],
            "eval_seed": seed,
            "trials": p["trials"],
            "dt": scene.config.dt,
            "summary": results["methods"][m],
            "collision": o.collision.astype(int).tolist(),
            "completion": o.completion.astype(int).tolist(),
            "end_step": o.end_step.astype(int).tolist(),
        }
        atomic_write_json(path, undefined_as_null(rec), indent=None, sort_keys=True)  # no completion: null time


def calibrate_filter(p: dict) -> None:
    """params: seeds, trials, thresholds, tolerance, filter_out (None: the shipped SLIDE policy's), out
    (the Markdown report), command."""
    from comparisons.calibrate_filter import calibrate, calibration_report, filter_file
    from slide.io import atomic_write_text

    filter_out = Path(p["filter_out"]) if p.get("filter_out") else filter_file()
    rec = calibrate(p["seeds"], p["trials"], p["thresholds"], p["tolerance"], out=filter_out, command=p["command"])
    atomic_write_text(p["out"], calibration_report(rec, filter_out, p["command"]))


JOBS: dict[str, Callable[[dict], None]] = {
    "data": make_data,
    "train-predictor": train_predictor,
    "train-policy": train_policy,
    "evaluate": evaluate,
    "calibrate-filter": calibrate_filter,
}


def resolve_job(name: str) -> Callable[[dict], None]:
    """The job `name`: one of JOBS, or `module:function`."""
    if name in JOBS:
        return JOBS[name]
    module, sep, function = name.partition(":")
    if not sep:
        raise ValueError(f"unknown job {name!r}; the jobs are {', '.join(JOBS)} (or module:function)")
    return getattr(importlib.import_module(module), function)
