"""`slide sweep` and `slide sweep-report`: methods x training seeds x scenes as one command.

    slide sweep --methods robust-ra,marginal-ra,slide --seeds 0-4 --out runs/sweeps/NAME
    slide sweep ... --address auto          # join a running Ray cluster instead of starting a local one
    slide sweep ... --backend local         # processes on this machine, no Ray
    slide sweep-report runs/sweeps/NAME     # the report again, from the folder alone

The sweep itself is comparisons.orchestration.sweep: its tasks run on Ray (declaring `num_cpus`, and
`num_gpus` with `--device cuda`, so a cluster schedules them unchanged) or as local processes. A
killed worker's task is retried (`--max-retries`, by Ray or the local backend) and resumes its checkpoint;
a killed sweep started again with the same command skips what is done and resumes the rest.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from comparisons.cli.args import Output, add_solver_options, check_device, check_outputs, number, positive_int

if TYPE_CHECKING:
    from comparisons.orchestration.request import Request
# comparisons.orchestration.sweep (and the slide modules it needs) is imported where it is used, so that every other
# `slide` command starts as fast as before


def sweep_args(p: argparse.ArgumentParser) -> None:
    from slide.config import DEFAULT_SCENE

    p.add_argument("--methods", required=True, help="comma-separated: robust-ra, marginal-ra, slide")
    p.add_argument("--seeds", required=True, help="training seeds: 0-4, 1,2 or 0-2,7")
    p.add_argument("--scene", default=DEFAULT_SCENE, help="named scene, or several comma-separated")
    p.add_argument("--preset", default="paper", help="solver preset (slide.presets: paper, quick)")
    add_solver_options(p, "a SolverConfig field for every run (repeatable), as in `slide train-policy`")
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
        "--backend",
        choices=("ray", "local"),
        default="ray",
        help="ray: Ray tasks (a local Ray, or the cluster of --address); local: processes on this machine",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help="with --backend local: CPUs busy at once (default: the cores this process may use)",
    )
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
    p.add_argument(
        "--max-retries",
        type=number(int, 0),
        default=3,
        help="retries of a task whose worker process died (killed, out of memory)",
    )


def request_from_args(a: argparse.Namespace) -> Request:
    """The Request of a `slide sweep` command line; every check fails here, before any work."""
    from comparisons.orchestration.request import Request, parse_list, parse_seeds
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
    from comparisons.orchestration.sweep import run_sweep

    req = request_from_args(a)
    backend = backend_from_args(a)
    check_device("--device", req.device)
    check_trial_count("--trials", req.trials)
    # a failed sweep keeps its folder: the same command again resumes it
    check_outputs([Output("--out", a.out, kind="dir", keep_partial=True)])
    run_sweep(req, a.out, cpus=a.cpus_per_run, backend=backend)


def backend_from_args(a: argparse.Namespace):
    """What makes the sweep's backend (called only if a task is left to run)."""
    from comparisons.orchestration.graph import LocalBackend, RayBackend

    if a.backend == "local":
        if a.address is not None:
            raise ValueError("--address names a Ray cluster; it needs --backend ray")
        from comparisons.parallel import default_workers

        return lambda: LocalBackend(a.workers or default_workers(), a.max_retries)
    if a.workers is not None:
        raise ValueError("--workers sizes the local backend; with Ray the cluster's CPUs decide (--backend local)")
    return lambda: RayBackend(a.address, a.max_retries)


def report_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="a sweep folder (holding manifest.json)")


def report_run(a: argparse.Namespace) -> None:
    from comparisons.reports.sweep_report import write_report

    check_outputs([Output("dir", a.dir, kind="dir", exists=True)])
    for f in write_report(a.dir):
        print(f"wrote {f}")
