"""The `slide verify` and `slide calibrate-bound` commands.

slide verify --method slide --starts 500 --seed 0
slide verify --method all --out paper_results/verify
slide calibrate-bound --alphas 0.05,0.1,0.2 --write-alpha 0.1 --out paper_results/conformal
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from comparisons.cli.args import SEED_MAX, Output, check_outputs, command_line, number, positive_int, seed_int
from comparisons.cli.predictors import scene_arg


def _command(name: str, a: argparse.Namespace, add_args) -> str:
    """The command line that produced this run: sys.argv when run as `slide`, else (called as
    `comparisons.cli.main([...])`, e.g. from a test) rebuilt from the parsed options."""
    if Path(sys.argv[0]).name == "slide" and len(sys.argv) > 1 and sys.argv[1] == name:
        return "slide " + " ".join(shlex.quote(x) for x in sys.argv[1:])
    return command_line(name, a, add_args, every=True)


# --- slide verify ----------------------------------------------------------------------------------


def verify_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--method", default="all", help="robust-ra | marginal-ra | slide | all (every policy)")
    scene_arg(p)
    p.add_argument("--policy-dir", default=None, help="checkpoint folder (one --method only; default: the shipped one)")
    p.add_argument(
        "--predictors",
        default=None,
        help="rebuild the belief games' predictors from this folder (e.g. calibrated checkpoints)",
    )
    p.add_argument("--starts", type=positive_int, default=500, help="start states sampled")
    p.add_argument("--seed", type=seed_int, default=0, help="seed of the start states and of the humans' noise")
    p.add_argument("--out", default="paper_results/verify", help="folder for verify.md, verify.json and the maps")


def verify_run(a: argparse.Namespace) -> None:
    import torch

    from comparisons.evaluate import check_trial_count
    from comparisons.verify import run_verify
    from slide.policy_io import POLICY_METHODS, check_method

    methods = list(POLICY_METHODS) if a.method == "all" else [check_method(a.method)]
    if a.predictors is not None:
        methods = [m for m in methods if m != "robust-ra"] if a.method == "all" else methods
    if a.policy_dir is not None and len(methods) > 1:
        raise ValueError("--policy-dir needs one --method (it names one checkpoint folder)")
    check_trial_count("--starts", a.starts)
    with check_outputs([Output("--out", a.out, kind="dir")]):  # a new folder goes again if the command fails
        torch.set_num_threads(1)
        run_verify(
            methods,
            a.scene,
            Path(a.out),
            _command("verify", a, verify_args),
            a.policy_dir,
            a.starts,
            a.seed,
            predictor_dir=a.predictors,
        )


# --- slide calibrate-bound -------------------------------------------------------------------------


def _alphas(text: str) -> list[float]:
    from slide.conformal import check_alpha

    try:
        values = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise ValueError(f"--alphas wants comma-separated numbers in (0, 1), e.g. 0.05,0.1; got {text!r}") from None
    if not values:
        raise ValueError("--alphas is empty")
    return [check_alpha(v) for v in values]


def calibrate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--predictors", default=None, help="folder with marginal.pt and cbp.pt (default: the shipped ones)")
    scene_arg(p)
    p.add_argument("--alphas", default="0.05,0.1,0.2", help="miscoverage levels: coverage 1 - alpha is asked for")
    p.add_argument(
        "--calibration-trajectories",
        type=positive_int,
        default=2000,
        help="calibration trajectories (one prediction point drawn from each)",
    )
    p.add_argument(
        "--delta",
        type=number(float, 0.0, strict_low=True, high=1.0),
        default=0.05,
        help="training-conditional level: with probability >= 1 - delta over the calibration set the "
        "coverage is >= 1 - alpha (the written checkpoints use this z); the plain split-conformal "
        "z (coverage >= 1 - alpha on average) is reported beside it",
    )
    p.add_argument(
        "--test-trajectories",
        type=positive_int,
        default=500,
        help="test trajectories per human (every prediction point of each)",
    )
    p.add_argument(
        "--seed",
        type=seed_int,
        default=101,
        help="calibration data seed; the test sets use seed+10 (influenceable), +20, +30 (never 0, training's)",
    )
    p.add_argument(
        "--write-alpha",
        type=float,
        default=None,
        help="also write calibrated checkpoints for this alpha into OUT/predictors-alpha<alpha>/",
    )
    p.add_argument("--out", default="paper_results/conformal", help="folder for coverage.md and coverage.json")


def calibrate_run(a: argparse.Namespace) -> None:
    alphas, write_alpha = _check_calibration_args(a)
    with check_outputs([Output("--out", a.out, kind="dir")]):  # a new folder goes again if the command fails
        _calibrate_bound(a, alphas, write_alpha)


def _check_calibration_args(a: argparse.Namespace) -> tuple[list[float], float | None]:
    """The alphas and the alpha to write, every option checked before any work."""
    from slide.conformal import check_alpha

    alphas = _alphas(a.alphas)
    if not 0.0 < a.delta < 1.0:
        raise ValueError(f"--delta must be in (0, 1), got {a.delta}")
    write_alpha = None if a.write_alpha is None else check_alpha(a.write_alpha)
    if write_alpha is not None and not any(math.isclose(write_alpha, x) for x in alphas):
        raise ValueError(f"--write-alpha {write_alpha:g} is not among --alphas {a.alphas}")
    if a.seed in (0, 1, 2) or any(a.seed + k in (0, 1, 2) for k in (10, 20, 30)):
        raise ValueError(f"--seed {a.seed} overlaps the training data's generator seeds (0, 1, 2); use e.g. 101")
    if a.seed + 30 > SEED_MAX:
        raise ValueError(f"--seed {a.seed}: the test sets use seed + 30, which must stay <= 2**63 - 1")
    return alphas, write_alpha


def _calibrate_bound(a: argparse.Namespace, alphas: list[float], write_alpha: float | None) -> None:
    import torch

    from slide.config import scene_config
    from slide.conformal import one_point_per_trajectory, save_calibrated
    from slide.paths import predictors_dir
    from slide.predictor_io import load_predictor
    from slide.predictors import dataset_examples
    from slide.scene import Scene

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    scene = Scene(scene_config(a.scene))
    folder = Path(a.predictors) if a.predictors else predictors_dir()
    box = (scene.human_low.float(), scene.human_high.float())
    command = _command("calibrate-bound", a, calibrate_args)
    like = _data_like_training(scene, folder)
    cal_data, tests = _calibration_data(scene, a, like)
    rec = _coverage_record(a, command, folder, like)
    for kind in ("marginal", "cbp"):
        model = load_predictor(folder / f"{kind}.pt", scene, kind)
        cal = one_point_per_trajectory(cal_data, model, a.seed)
        test_ex = {h: dataset_examples(d, model.config) for h, d in tests.items()}
        res, zs = _predictor_results(model, cal, test_ex, box, alphas, a.delta)
        for alpha, z in zs:
            if write_alpha is not None and math.isclose(alpha, write_alpha):
                path = Path(a.out) / f"predictors-alpha{alpha:g}" / f"{kind}.pt"
                record = {"alpha": alpha, "delta": a.delta, "z": z, "calibration": rec["calibration"]}
                save_calibrated(model, z, path, command=command, record=record)
        rec["predictors_results"][kind] = res
        print(f"calibrate-bound: {kind} done", flush=True)
    rec["wall_time_s"] = round(time.perf_counter() - t0, 1)
    print(write_coverage(Path(a.out), rec, alphas))


def _data_like_training(scene, folder: Path) -> dict[str, Any]:
    """The data options of the predictors' training set (recorded in the checkpoint): calibration and
    test data come from the distribution they were trained on, at other generator seeds."""
    from slide.data import DataConfig
    from slide.predictor_io import load_predictor

    trained = load_predictor(folder / "cbp.pt", scene, "cbp").meta.get("data_config", {})
    return dict(
        robot_goal_hazard=float(trained.get("robot_goal_hazard", DataConfig.robot_goal_hazard)),
        robot_mix=tuple((str(n), float(w)) for n, w in trained.get("robot_mix", DataConfig.robot_mix)),
    )


def _calibration_data(scene, a: argparse.Namespace, like: dict[str, Any]) -> tuple[dict, dict]:
    """The calibration dataset (seed --seed) and one test dataset per human (seed + 10, + 20, + 30)."""
    from slide.data import DataConfig, generate_interactions
    from slide.humans import HUMAN_KINDS

    cal_data = generate_interactions(scene, DataConfig(trajectories=a.calibration_trajectories, seed=a.seed, **like))
    tests = {
        h: generate_interactions(
            scene, DataConfig(trajectories=a.test_trajectories, seed=a.seed + 10 * (i + 1), human_kind=h, **like)
        )
        for i, h in enumerate(HUMAN_KINDS)
    }
    return cal_data, tests


def _coverage_record(a: argparse.Namespace, command: str, folder: Path, like: dict[str, Any]) -> dict:
    """coverage.json's record of the run's options and data, before any result."""
    from slide.humans import HUMAN_KINDS
    from slide.io import git_commit

    return {
        "command": command,
        "commit": git_commit(),
        "scene": a.scene,
        "predictors": str(folder),
        "data_like_training": {"robot_goal_hazard": like["robot_goal_hazard"], "robot_mix": like["robot_mix"]},
        "delta": a.delta,
        "calibration": {
            "trajectories": a.calibration_trajectories,
            "seed": a.seed,
            "points": "one uniformly drawn prediction point per trajectory (exchangeable)",
        },
        "test": {
            h: {"trajectories": a.test_trajectories, "seed": a.seed + 10 * (i + 1), "points": "every prediction point"}
            for i, h in enumerate(HUMAN_KINDS)
        },
        "predictors_results": {},
    }


def _predictor_results(model, cal, test_ex: dict, box, alphas: list[float], delta: float) -> tuple[dict, list]:
    """One predictor's bound statistics on each test set: at the paper's z, and at the z calibrated for each
    alpha (training-conditional at `delta`, and on average: "<alpha>-marginal"); also [(alpha, z)]."""
    from slide.conformal import bound_stats, calibrate_z

    def stats(z: float) -> dict:
        return {h: bound_stats(model, ex, z, *box).to_dict() for h, ex in test_ex.items()}

    res: dict[str, Any] = {
        "epsilon": model.config.bound_epsilon,
        "paper_z": model.config.bound_z,
        "paper": stats(model.config.bound_z),
        "calibrated": {},
    }
    zs = []
    for alpha in alphas:
        z_mean, _ = calibrate_z(model, cal, alpha)
        z, _ = calibrate_z(model, cal, alpha, delta=delta)
        for key, zz in ((f"{alpha:g}", z), (f"{alpha:g}-marginal", z_mean)):
            res["calibrated"][key] = {"z": zz, **stats(zz)}
        zs.append((alpha, z))
    return res, zs


def write_coverage(out: Path, rec: dict, alphas: list[float]) -> str:
    """coverage.json (strict: an unattainable coverage's z = inf, the whole torque box, is written as
    null) and coverage.md into `out`; returns the markdown."""
    from slide.io import atomic_write_json, atomic_write_text, undefined_as_null

    out.mkdir(parents=True, exist_ok=True)
    rec = {**rec, "z_null_means": "inf: coverage not attainable from these calibration points (the whole torque box)"}
    atomic_write_json(out / "coverage.json", undefined_as_null(rec))
    md = coverage_markdown(rec, alphas)
    atomic_write_text(out / "coverage.md", md)
    return md


def coverage_markdown(rec: dict, alphas: list[float]) -> str:
    from slide.humans import HUMAN_KINDS

    lines = [
        "# Calibrated human control bounds (split conformal)",
        "",
        "Coverage: the share of held-out prediction points whose next-second torques (both joints, all "
        "10 steps) lie inside the bound. z* is the ⌈(n+1)(1−α)⌉-th smallest calibration score (score = "
        f"the smallest z whose bound contains them all); {rec['calibration']['trajectories']} calibration "
        f"trajectories (seed {rec['calibration']['seed']}, influenceable human), one point each; "
        f"{rec['test']['influenceable']['trajectories']} test trajectories per human, every point. Width: "
        "mean bound width per joint (N·m, as Table III; the box is 20 N·m). *Split conformal*: coverage >= 1 − α "
        "on average over calibration sets; *training-conditional*: the rank raised so that coverage >= 1 − α with "
        f"probability >= 1 − δ over the calibration set (its z is what `--write-alpha` checkpoints carry).",
        "",
        "| Predictor | Bound | z | "
        + " | ".join(f"Coverage ({h})" for h in HUMAN_KINDS)
        + " | Width (influenceable) |",
        "|---|---|---|" + "---|" * (len(HUMAN_KINDS) + 1),
    ]
    for kind, res in rec["predictors_results"].items():
        rows = [(f"paper (z = {res['paper_z']:g})", res["paper_z"], res["paper"])]
        for al in alphas:
            for key, name in (
                (f"{al:g}-marginal", f"split conformal, 1 − α = {1 - al:g}"),
                (f"{al:g}", f"training-conditional (δ = {rec['delta']:g}), 1 − α = {1 - al:g}"),
            ):
                rows.append((name, res["calibrated"][key]["z"], res["calibrated"][key]))
        for name, z, cells in rows:
            cov = " | ".join(f"{100 * cells[h]['coverage']:.1f}%" for h in HUMAN_KINDS)
            w = cells["influenceable"]["width"]
            lines.append(f"| {kind} | {name} | {z:.3f} | {cov} | [{w[0]:.1f}, {w[1]:.1f}] |")
    lines += ["", f"Produced by `{rec['command']}` at commit `{rec['commit']}` in {rec['wall_time_s']:.0f} s.", ""]
    return "\n".join(lines)
