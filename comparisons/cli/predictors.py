"""CLI commands for interaction data and the behaviour predictors.

    slide data --trajectories 3000 --seed 0 --out runs/data/train.pt
    slide data --trajectories 100 --seed 1000 --out runs/data/test.pt
    slide train-predictor --kind marginal --data runs/data/train.pt --out runs/predictors/marginal.pt
    slide train-predictor --kind cbp --data runs/data/train.pt --out runs/predictors/cbp.pt
    slide eval-predictors --data runs/data/test.pt --marginal runs/predictors/marginal.pt \
        --cbp runs/predictors/cbp.pt --out runs/tables
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from comparisons.cli.args import Output, check_outputs, number, positive_int, seed_int
from comparisons.cli.args import command_line as _command_line
from slide.paths import predictor_path


# --- data ---
def data_args(p: argparse.ArgumentParser) -> None:
    from slide.data import DataConfig

    d = DataConfig()
    p.add_argument("--trajectories", type=positive_int, default=d.trajectories, help="trajectories generated")
    p.add_argument("--seed", type=seed_int, default=d.seed, help="generator seed of the rollouts")
    p.add_argument("--out", required=True, help="dataset path (.pt), e.g. runs/data/train.pt")
    p.add_argument(
        "--hazard",
        type=number(float, 0.0, high=1.0),
        default=d.robot_goal_hazard,
        help="per-step probability that the robot re-draws its goal",
    )
    p.add_argument(
        "--robot-mix",
        default="nominal",
        help="the robots of the data: 'nominal', 'deployment' (slide.data.DEPLOYMENT_MIX: the speeds "
        "learned policies deploy at) or NAME:WEIGHT,... of slide.data.ROBOT_CONTROLLERS",
    )
    scene_arg(p)


def parse_mix(spec: str) -> tuple[tuple[str, float], ...]:
    """'nominal' | 'deployment' | 'nominal:0.5,straight-line:0.5' -> DataConfig.robot_mix."""
    from slide.data import DEPLOYMENT_MIX

    if spec == "deployment":
        return DEPLOYMENT_MIX
    out = []
    for part in spec.split(","):
        name, _, w = part.strip().partition(":")
        try:
            out.append((name, float(w) if w else 1.0))
        except ValueError:
            raise ValueError(f"--robot-mix: weight of {name!r} must be a number, got {w!r}") from None
    return tuple(out)


def scene_arg(p: argparse.ArgumentParser) -> None:
    """The --scene option of every command that builds a scene (data, predictors, evaluate)."""
    from slide.config import DEFAULT_SCENE, SCENES

    p.add_argument(
        "--scene",
        default=DEFAULT_SCENE,
        help=f"named scene ({' | '.join(SCENES)}); artefacts record it and loaders check it",
    )


def data_run(a: argparse.Namespace) -> None:
    from slide.config import scene_config
    from slide.data import DataConfig, generate_interactions, save_dataset, summary
    from slide.scene import Scene

    cfg = DataConfig(
        trajectories=a.trajectories, seed=a.seed, robot_goal_hazard=a.hazard, robot_mix=parse_mix(a.robot_mix)
    )
    with check_outputs([Output("--out", a.out)]):
        scene = Scene(scene_config(a.scene))
        t0 = time.time()
        data = generate_interactions(scene, cfg, progress=sys.stderr.isatty())
        data["command"] = _command_line("data", a, data_args)
        save_dataset(data, a.out)
    s = summary(data)
    print(
        f"wrote {a.out} in {time.time() - t0:.1f} s: {s['trajectories']} trajectories, {s['points']} points, "
        f"{100 * s['interactive_share']:.1f}% interactive, {s['human_goal_changes_per_trajectory']:.2f} human "
        f"and {s['robot_goal_changes_per_trajectory']:.2f} robot goal changes per trajectory, "
        f"{100 * s['trajectories_with_contact']:.0f}% of trajectories with arm contact; robot end-effector speed "
        f"1st/50th/99th percentile {s['robot_ee_speed_p1']:.3f}/{s['robot_ee_speed_p50']:.3f}/"
        f"{s['robot_ee_speed_p99']:.3f} m/s"
    )


# --- train-predictor ---
def train_args(p: argparse.ArgumentParser) -> None:
    from slide.predictor_io import DEFAULT_DATA
    from slide.train_predictor import TrainConfig

    t = TrainConfig()
    p.add_argument("--kind", required=True, choices=("marginal", "cbp"), help="which predictor")
    p.add_argument("--data", default=DEFAULT_DATA, help="training dataset (from `slide data`)")
    p.add_argument("--out", default=None, help="checkpoint path (default runs/predictors/KIND.pt)")
    p.add_argument(
        "--overwrite-shipped",
        action="store_true",
        help=f"allow --out inside the shipped checkpoints ({predictor_path('KIND').parent})",
    )
    p.add_argument("--epochs", type=positive_int, default=t.epochs, help="training epochs at most")
    p.add_argument("--batch-size", type=positive_int, default=t.batch_size, help="examples per Adam step")
    p.add_argument("--lr", type=number(float, 0.0, strict_low=True), default=t.lr, help="Adam's learning rate")
    p.add_argument(
        "--patience",
        type=positive_int,
        default=t.patience,
        help="epochs without a better validation loss before stopping",
    )
    p.add_argument(
        "--max-minutes",
        type=number(float, 0.0),
        default=t.max_minutes,
        help="optional wall-time cap (default none: training stops by epochs or patience, the same on every machine)",
    )
    p.add_argument("--seed", type=seed_int, default=t.seed, help="split, initialisation and batch order")
    p.add_argument(
        "--threads",
        type=positive_int,
        default=1,
        help="torch threads (1: small matrices gain little from more, and cores are shared)",
    )
    scene_arg(p)


def train_run(a: argparse.Namespace) -> None:
    import torch

    from slide.config import scene_config
    from slide.scene import Scene
    from slide.train_predictor import TrainConfig, train_from_file

    cfg = TrainConfig(
        epochs=a.epochs, batch_size=a.batch_size, lr=a.lr, patience=a.patience, max_minutes=a.max_minutes, seed=a.seed
    )
    out = a.out or f"runs/predictors/{a.kind}.pt"
    a.out = out
    meta_out = Path(out).with_name(Path(out).stem + ".meta.json")  # written beside it (train_from_file)
    guard = check_outputs(
        [Output("--out", out), Output("--out (its meta file)", meta_out)], overwrite_shipped=a.overwrite_shipped
    )
    if not Path(a.data).is_file():
        raise FileNotFoundError(f"--data {a.data}: no such dataset (make one with `slide data --out {a.data}`)")
    torch.set_num_threads(a.threads)
    with guard:
        scene = Scene(scene_config(a.scene))
        meta = train_from_file(
            a.data, a.kind, out, cfg, scene=scene, command=_command_line("train-predictor", a, train_args)
        )
    m = meta["metrics"]
    print(
        f"wrote {out} ({m['epochs_run']} epochs, {m['stop_reason']}, {meta['wall_time_s']:.0f} s); "
        f"validation ADE {m['best_val']['ade']:.4f} m, FDE {m['best_val']['fde']:.4f} m"
    )


# --- eval-predictors ---
def eval_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--data",
        default=None,
        help="held-out dataset file (default: regenerate the held-out set in memory, identical to "
        "`slide data --trajectories 100 --seed 1000`)",
    )
    p.add_argument("--marginal", default=None, help=f"default {predictor_path('marginal')}")
    p.add_argument("--cbp", default=None, help=f"default {predictor_path('cbp')}")
    p.add_argument("--out", default="paper_results", help="output folder")
    p.add_argument(
        "--threads", type=positive_int, default=1, help="torch threads (the bound benchmark runs with these)"
    )


def eval_run(a: argparse.Namespace) -> None:
    import torch

    from comparisons.reports.prediction_tables import write_prediction_tables

    with check_outputs([Output("--out", a.out, kind="dir")]):
        torch.set_num_threads(a.threads)
        res = write_prediction_tables(
            a.out, a.data, a.marginal, a.cbp, command=_command_line("eval-predictors", a, eval_args)
        )
    for f in res["files"]:
        print(f"wrote {f}")
