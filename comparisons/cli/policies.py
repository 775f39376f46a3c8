"""`slide train-policy`: train Robust-RA, Marginal-RA or SLIDE and export the policy.

The solver's settings are one SolverConfig: `--preset NAME` (default the method's, `paper`;
`--quick` = `--preset quick`), then the fields of `--config FILE.toml`, then each `--set key=value`
(any SolverConfig field, `section.field` or `field`, parsed by its type), or the field's own
option, generated from the config (`--backup.gamma_end 0.95`). The export's meta.json records the command that
trains the same config again, regenerated from it (slide.presets.command_line).
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from comparisons.cli.args import Output, add_solver_options, check_outputs, number, positive_int, seed_int
from comparisons.cli.predictors import scene_arg

if TYPE_CHECKING:
    from slide.train_policy import TrainRun


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--method", required=True, help="robust-ra | marginal-ra | slide")
    _add_folder_args(p)
    _add_config_args(p)
    _add_game_args(p)
    _add_export_args(p)
    add_solver_options(
        p,
        "set one SolverConfig field, as section.field or field (after --config; repeatable), "
        "e.g. --set backup.gamma_end=0.95; every field also has its own option below",
    )


def _add_folder_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run-dir", default=None, help="training state, log and curve (default runs/<method>)")
    p.add_argument(
        "--out",
        default=None,
        help="export folder (default <run-dir>/export); one inside the shipped checkpoints needs --overwrite-shipped",
    )
    p.add_argument(
        "--overwrite-shipped",
        action="store_true",
        help="allow --out inside the shipped checkpoints (paper_results/checkpoints or $SLIDE_CHECKPOINTS)",
    )
    p.add_argument("--resume", action="store_true", help="continue an interrupted run from its checkpoint")


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--preset",
        default=None,
        metavar="NAME",
        help="named solver settings (slide.presets: paper, quick, or a method's name; default the method's)",
    )
    p.add_argument("--quick", action="store_true", help="tiny sizes, for a smoke test (= --preset quick)")
    p.add_argument(
        "--config",
        default=None,
        metavar="FILE.toml",
        help="a TOML table of SolverConfig fields applied on top of the preset",
    )
    p.add_argument("--seed", type=seed_int, default=None, help="solver seed (= --set seed=N)")
    p.add_argument(
        "--threads",
        type=positive_int,
        default=None,
        metavar="N",
        help="torch threads for the training (default: OMP_NUM_THREADS, else every core; a resumed "
        "run keeps its own); numpy's BLAS runs on one",
    )


def _add_game_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--failure-buffer",
        type=number(float, 0.0),
        default=0.0,
        metavar="M",
        help="train with arms closer than M metres counted as a collision (evaluation unchanged)",
    )
    p.add_argument(
        "--predictors",
        default=None,
        metavar="DIR",
        help="the scene's trained predictors (marginal-ra, slide; default paper_results/checkpoints/predictors)",
    )
    scene_arg(p)


def _add_export_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--export-only",
        action="store_true",
        help="with --resume: export the run's last checkpoint without training further",
    )
    p.add_argument(
        "--extend",
        type=number(int, 0),
        default=0,
        metavar="STEPS",
        help="with --resume: lengthen the alternating phase by STEPS gradient steps",
    )
    p.add_argument(
        "--average-robot",
        type=number(int, 0),
        default=None,
        metavar="K",
        help="with --resume --export-only: export the weight average of the last K robots of a run "
        "trained with --set average_robot=K' (0 = the final robot)",
    )


def request(a: argparse.Namespace) -> TrainRun:
    """The training request of parsed arguments (TrainRun checks them all). A config is built for a
    new run, and for a resumed one given --config, --set or --seed (which the request refuses)."""
    from slide import presets
    from slide.config import scene_config
    from slide.train_policy import TrainRun

    settings = presets.parse_settings(a.settings)
    if a.seed is not None:
        settings["seed"] = a.seed
    config = None
    if not a.resume or a.config or settings:
        preset_name = "quick" if a.quick else (a.preset or presets.method_preset(a.method))
        config = presets.solver_config(preset_name, a.config, settings)
    return TrainRun(
        a.method,
        a.run_dir,
        a.out,
        resume=a.resume,
        quick=a.quick,
        preset=a.preset,
        config=config,
        export_only=a.export_only,
        extend=a.extend,
        failure_buffer=a.failure_buffer,
        scene_config=scene_config(a.scene),
        predictor_dir=a.predictors,
        export_changes=None if a.average_robot is None else {"average_robot": a.average_robot},
        overwrite_shipped=a.overwrite_shipped,
        threads=a.threads,
    )


def run(a: argparse.Namespace) -> None:
    from slide.train_policy import run_paths, train_policy

    req = request(a)
    run_dir, out = run_paths(a.method, a.run_dir, a.out, a.resume)
    # what a failed or killed training leaves is kept: --resume continues it
    outputs = [
        Output("--run-dir", run_dir, kind="dir", keep_partial=True),
        Output("--out", out, kind="dir", keep_partial=True),
    ]
    check_outputs(outputs, overwrite_shipped=a.overwrite_shipped)
    meta = train_policy(req)
    print(
        f"{a.method}: {meta['grad_steps']} gradient steps, {meta['env_steps']} env steps, "
        f"{meta['wall_time_s']:.0f} s; exported to {meta['out']}"
    )
