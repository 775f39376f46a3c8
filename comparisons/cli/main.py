"""The `slide` command line: evaluate, bench, reproduce (and the training commands).

Each command is a pair (add its arguments, run it) registered in `COMMANDS`; a `ValueError` or
`FileNotFoundError` raised by a command is printed as one clear line, never a deep traceback. A
command's module is imported, and its arguments added, only when that command is used (or its help
shown), so `slide CMD` loads CMD's dependencies only and `slide --help` loads no torch.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable

from comparisons.cli.args import DefaultsHelpFormatter, Output, check_outputs, number, positive_int, seed_int


# --- evaluate ---
def _evaluate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--methods", default="nosafety", help="comma-separated method names")
    p.add_argument("--human", default="influenceable", help="influenceable | stubborn | adversarial")
    p.add_argument("--trials", type=positive_int, default=1000, help="trials, the same for every method")
    p.add_argument("--seed", type=seed_int, default=0, help="seed of the starts and the humans' noise")
    p.add_argument("--out", default=None, help="results JSON path")
    p.add_argument("--histogram", default=None, help="completion-time histogram PNG path")
    p.add_argument(
        "--policy-dir",
        action="append",
        default=None,
        metavar="METHOD=DIR",
        help="load a learned method from DIR (e.g. robust-ra=runs/robust-ra/export) "
        "instead of paper_results/checkpoints/; repeatable",
    )
    p.add_argument(
        "--trials-out",
        default=None,
        metavar="FILE",
        help="one row per trial and method: .csv, or .parquet (needs pandas and pyarrow)",
    )
    p.add_argument(
        "--paired",
        action="append",
        default=None,
        metavar="A,B",
        help="A minus B on the same trials (collision, completion, time) with paired 95%% intervals; repeatable",
    )
    workers_arg(p)
    from comparisons.cli.predictors import scene_arg

    scene_arg(p)


def workers_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help="processes that run the closed loops at once (default: every core); results are the same for any count",
    )


def _prestart_workers(workers: int | None, runs: int) -> None:
    """Start the closed loops' worker processes now, so that their imports overlap this command's
    own (comparisons.pool; a run the pool does not fit makes its own)."""
    from comparisons.pool import default_workers, prestart

    prestart(min(default_workers() if workers is None else workers, runs) - 1)


def _evaluate(a: argparse.Namespace) -> None:
    _prestart_workers(a.workers, len([m for m in a.methods.split(",") if m.strip()]))
    from comparisons.evaluate import Trials, check_trial_count
    from comparisons.methods import parse_methods, parse_policy_dirs
    from comparisons.reports.intervals import intervals_record, paired_difference, paired_lines, parse_pairs
    from comparisons.reports.tables import evaluate_methods, print_table, save_histogram, write_results
    from comparisons.reports.trials_out import check_trials_out, trial_columns, write_trials
    from slide.config import scene_config
    from slide.humans import check_human_kind
    from slide.scene import Scene

    methods = parse_methods(a.methods)  # everything is checked before any work
    check_human_kind(a.human)
    dirs = parse_policy_dirs(a.policy_dir)
    unused = sorted(set(dirs) - set(methods))
    if unused:
        raise ValueError(f"--policy-dir names {', '.join(unused)}, which --methods does not request")
    if a.histogram and not a.histogram.lower().endswith((".png", ".pdf", ".svg")):
        raise ValueError(f"--histogram {a.histogram}: give a .png, .pdf or .svg path")
    check_trial_count("--trials", a.trials)
    pairs = parse_pairs(a.paired, methods)
    check_trials_out(a.trials_out)
    outputs = [Output("--out", a.out), Output("--histogram", a.histogram), Output("--trials-out", a.trials_out)]
    with check_outputs(outputs):
        scene = Scene(scene_config(a.scene))
        results, outcomes = evaluate_methods(
            a.methods, a.human, a.trials, a.seed, scene, policy_dirs=dirs, workers=a.workers
        )
        dt = scene.config.dt
        results["intervals"] = intervals_record(outcomes, dt, results)
        results["paired"] = {f"{x} minus {y}": paired_difference(outcomes[x], outcomes[y], dt) for x, y in pairs}
        print_table(results, results["intervals"]["methods"])
        print("\n".join(paired_lines(results["paired"])))
        if a.trials_out:
            write_trials(a.trials_out, trial_columns(Trials.sample(scene, a.trials, a.seed), outcomes, a.human, dt))
            print(f"wrote {a.trials_out}")
        if a.out:
            write_results(results, a.out)
            print(f"wrote {a.out}")
        if a.histogram:
            save_histogram(outcomes, scene.config.dt, a.histogram, f"{a.human} human, {a.trials} trials")
            print(f"wrote {a.histogram}")


# --- bench ---
def _bench_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="paper_results/benchmarks.md", help="the Markdown report")
    p.add_argument("--quick", action="store_true", help="small sizes (for a smoke test)")


def _bench(a: argparse.Namespace) -> None:
    from comparisons.bench.run import run_benchmarks

    with check_outputs([Output("--out", a.out)]):
        print(run_benchmarks(a.out, quick=a.quick))


# --- reproduce ---
def _reproduce_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="paper_results", help="folder for the tables, figures and their record")
    p.add_argument("--trials", type=positive_int, default=1000, help="closed-loop trials per table row")
    p.add_argument("--seed", type=seed_int, default=0, help="seed of the tables' trials")
    p.add_argument(
        "--retrain",
        action="store_true",
        help="first run the whole pipeline from nothing: data, predictors, the three policies "
        "(hours; the plan and its estimate are printed before anything runs)",
    )
    p.add_argument("--jobs", type=positive_int, default=2, help="with --retrain: stages run at once")
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="with --retrain: where the stages run: processes on this machine, or Ray tasks (a local Ray, "
        "or the cluster of RAY_ADDRESS; the folders must be on storage every node shares)",
    )
    p.add_argument("--dry-run", action="store_true", help="with --retrain: print the plan and estimate only")
    workers_arg(p)


def _reproduce(a: argparse.Namespace) -> None:
    from comparisons.evaluate import check_trial_count
    from comparisons.orchestration.reproduce import reproduce

    stage_times = None
    if (a.dry_run or a.backend != "local") and not a.retrain:
        raise ValueError("--dry-run and --backend only apply to --retrain")
    check_trial_count("--trials", a.trials)
    # a new --out folder is removed if the command fails; an existing one keeps what was written
    with check_outputs([Output("--out", a.out, kind="dir")]):
        if a.retrain:
            from comparisons.orchestration.graph import RayBackend
            from comparisons.orchestration.retrain import retrain

            backend = RayBackend() if a.backend == "ray" and not a.dry_run else None
            stage_times = retrain(a.jobs, dry_run=a.dry_run, backend=backend)
            if a.dry_run:
                return
        reproduce(a.out, trials=a.trials, seed=a.seed, retrain_wall_time_s=stage_times, workers=a.workers)


# --- calibrate-filter ---
def _calibrate_args(p: argparse.ArgumentParser) -> None:
    from comparisons.calibrate_filter import DEFAULT_THRESHOLDS

    p.add_argument("--seeds", default="1,2", help="calibration seeds, e.g. 1,2 or 1-4 (never 0, the tables' seed)")
    p.add_argument("--trials", type=positive_int, default=1000, help="trials per seed")
    p.add_argument(
        "--thresholds", default=",".join(f"{t:g}" for t in DEFAULT_THRESHOLDS), help="comma-separated candidates"
    )
    p.add_argument(
        "--tolerance",
        type=number(float, 0.0, high=1.0),
        default=0.005,
        help="allowed collision rate above SLIDE's own, in [0, 1] (0.005 = half a point)",
    )
    p.add_argument("--out", default="paper_results/slide_filter_calibration.md", help="the Markdown report")
    p.add_argument(
        "--filter-out",
        default=None,
        metavar="FILE.json",
        help="where the chosen threshold is written (default: the shipped SLIDE checkpoint's filter.json, "
        "which the slide-filter method reads; that one needs --overwrite-shipped)",
    )
    p.add_argument(
        "--overwrite-shipped",
        action="store_true",
        help="allow --filter-out (and --out) inside the shipped checkpoints (paper_results/checkpoints or "
        "$SLIDE_CHECKPOINTS)",
    )


def _calibrate(a: argparse.Namespace) -> None:
    from pathlib import Path

    from comparisons.calibrate_filter import calibrate, filter_file
    from comparisons.evaluate import check_trial_count
    from comparisons.orchestration.request import parse_seeds

    seeds = list(parse_seeds(a.seeds, "--seeds"))
    if 0 in seeds:
        raise ValueError("--seeds: seed 0 is the evaluation seed of the tables; calibrate on other seeds")
    thresholds = parse_thresholds(a.thresholds)
    check_trial_count("--trials", a.trials)
    filter_out = Path(a.filter_out) if a.filter_out else filter_file()
    outputs = [Output("--out", a.out), Output("--filter-out", filter_out)]
    command = (
        f"slide calibrate-filter --seeds {a.seeds} --trials {a.trials} --thresholds {a.thresholds} "
        f"--tolerance {a.tolerance:g}"
        + (f" --filter-out {a.filter_out}" if a.filter_out else "")
        + (" --overwrite-shipped" if a.overwrite_shipped else "")
    )
    with check_outputs(outputs, overwrite_shipped=a.overwrite_shipped):
        rec = calibrate(seeds, a.trials, thresholds, a.tolerance, out=filter_out, command=command)
        _write_calibration(a, rec, filter_out, command)


def parse_thresholds(text: str) -> list[float]:
    """--thresholds: comma-separated finite numbers, at least one."""
    from safefilters.interface import check_number

    try:
        values = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise ValueError(f"--thresholds must be comma-separated numbers, got {text!r}") from None
    if not values:
        raise ValueError("--thresholds is empty; give at least one threshold")
    for v in values:
        check_number("--thresholds: each threshold", v)
    return values


def _write_calibration(a: argparse.Namespace, rec: dict, filter_out, command: str) -> None:
    """The calibration's Markdown report into --out (and to stdout)."""
    from comparisons.calibrate_filter import calibration_report
    from slide.io import atomic_write_text

    md = calibration_report(rec, filter_out, command)
    atomic_write_text(a.out, md)
    print(md)


def _lazy(module: str, name: str) -> Callable:
    """`comparisons.<module>.<name>`, imported at its first call."""

    def call(arg):
        return getattr(importlib.import_module(f"{__package__}.{module}"), name)(arg)

    call.__name__ = call.__qualname__ = f"{module}.{name}"
    return call


Command = tuple[str, str, Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], None]]
COMMANDS: list[Command] = [
    ("evaluate", "closed-loop evaluation of methods against a simulated human", _evaluate_args, _evaluate),
    ("bench", "simulator, controller and evaluation benchmarks", _bench_args, _bench),
    ("reproduce", "regenerate the paper's tables and figures into paper_results/", _reproduce_args, _reproduce),
    ("calibrate-filter", "choose the SLIDE value filter's threshold on calibration seeds", _calibrate_args, _calibrate),
    # data and behaviour predictors
    (
        "data",
        "generate interaction rollouts for the behaviour predictors",
        _lazy("predictors", "data_args"),
        _lazy("predictors", "data_run"),
    ),
    (
        "train-predictor",
        "train the marginal or conditional behaviour predictor",
        _lazy("predictors", "train_args"),
        _lazy("predictors", "train_run"),
    ),
    (
        "eval-predictors",
        "Tables II and III and Fig. 4 on held-out data",
        _lazy("predictors", "eval_args"),
        _lazy("predictors", "eval_run"),
    ),
    # reach-avoid policies
    (
        "train-policy",
        "train a reach-avoid policy (robust-ra, marginal-ra, slide)",
        _lazy("policies", "add_args"),
        _lazy("policies", "run"),
    ),
    # sweeps on Ray
    (
        "sweep",
        "train and evaluate methods x training seeds x scenes on Ray, with a report",
        _lazy("sweep", "sweep_args"),
        _lazy("sweep", "sweep_run"),
    ),
    (
        "sweep-report",
        "regenerate a sweep folder's report (Markdown, JSON, figure)",
        _lazy("sweep", "report_args"),
        _lazy("sweep", "report_run"),
    ),
    # calibrated bounds, verified safe sets
    (
        "verify",
        "post-verify learned safe sets: certified starts' safe-and-reach rates",
        _lazy("verify", "verify_args"),
        _lazy("verify", "verify_run"),
    ),
    (
        "calibrate-bound",
        "split-conformal calibration of the inferred human control bound",
        _lazy("verify", "calibrate_args"),
        _lazy("verify", "calibrate_run"),
    ),
    # one closed-loop trial as a GIF or MP4
    (
        "animate",
        "one trial of slide evaluate's closed loop as a GIF or MP4",
        _lazy("animate", "animate_args"),
        _lazy("animate", "animate_run"),
    ),
]


class _CommandParser(argparse.ArgumentParser):
    """A command's parser that adds its arguments (importing its module) when first used: to parse
    them, or to print its help or usage."""

    def __init__(self, *args, add_args: Callable[[argparse.ArgumentParser], None] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self._add_args = add_args

    def complete(self) -> _CommandParser:
        if self._add_args is not None:
            add_args, self._add_args = self._add_args, None
            add_args(self)
        return self

    def parse_known_args(self, args=None, namespace=None):
        self.complete()
        return super().parse_known_args(args, namespace)

    def format_help(self) -> str:
        self.complete()
        return super().format_help()

    def format_usage(self) -> str:
        self.complete()
        return super().format_usage()


def build_parser(lazy: bool = False) -> argparse.ArgumentParser:
    """The `slide` parser; every command's arguments added, or with `lazy` only the used command's
    (when it parses)."""
    parser = argparse.ArgumentParser(prog="slide", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_CommandParser)
    for name, help_text, add_args, run in COMMANDS:
        p = sub.add_parser(
            name, help=help_text, description=help_text, formatter_class=DefaultsHelpFormatter, add_args=add_args
        )
        p.set_defaults(run=run)
        if not lazy:
            p.complete()
    return parser


def main(argv: list[str] | None = None) -> int:
    # one thread unless told otherwise: the closed loop is many small tensor ops, and a second
    # thread that must be woken for each costs far more than it gains (25x slower measured
    # on 2 shared cores); set OMP_NUM_THREADS to override. `train-policy` sets its own for the
    # training (--threads, default every core: its gradient steps gain from a second). Read after
    # the arguments, so that --help works whatever it holds.
    args = build_parser(lazy=True).parse_args(argv)
    try:
        import torch

        from slide.threads import env_threads

        torch.set_num_threads(env_threads() or 1)
        args.run(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"slide {args.command}: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
