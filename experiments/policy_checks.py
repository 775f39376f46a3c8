"""The shared command line of the per-policy diagnostic scripts (experiments/*_check.py that roll out
learned policies): which policies, against which human, on which trials and scene."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass

import torch

from comparisons.cli.predictors import scene_arg
from comparisons.evaluate import Trials
from slide.config import scene_config
from slide.humans import check_human_kind
from slide.policy_io import check_method
from slide.scene import Scene


@dataclass
class PolicyCheck:
    args: argparse.Namespace
    scene: Scene
    trials: Trials
    methods: list[str]
    policy_dirs: dict[str, str]


def policy_check_setup(
    description: str, argv: list[str] | None = None, extra: Callable[[argparse.ArgumentParser], None] | None = None
) -> PolicyCheck:
    """Parse --methods, --human, --trials, --seed, --policy-dir METHOD=DIR and --scene (and what
    `extra` adds to the parser), validate them, build the scene and the trials (single-threaded
    torch), and print what is being run."""
    ap = argparse.ArgumentParser(description=description)
    if extra is not None:
        extra(ap)
    ap.add_argument("--methods", default="robust-ra,marginal-ra,slide")
    ap.add_argument("--human", default="influenceable")
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--policy-dir", action="append", default=[], metavar="METHOD=DIR")
    scene_arg(ap)
    args = ap.parse_args(argv)
    check_human_kind(args.human)
    dirs = dict(d.split("=", 1) for d in args.policy_dir)
    methods = [check_method(m) for m in args.methods.split(",")]
    torch.set_num_threads(1)
    scene = Scene(scene_config(args.scene))
    trials = Trials.sample(scene, args.trials, args.seed)
    print(f"{args.trials} trials vs the {args.human} human, seed {args.seed}, scene {args.scene}")
    return PolicyCheck(args, scene, trials, methods, dirs)


def run_policy_checks(
    check: PolicyCheck, measure: Callable[..., dict], columns: list[str], row: Callable[[str, dict], list[str]]
) -> dict[str, dict]:
    """`measure(method, scene, trials, human, policy_dir)` for each method, printed as a Markdown table."""
    print("| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    results = {}
    for m in check.methods:
        r = results[m] = measure(m, check.scene, check.trials, check.args.human, check.policy_dirs.get(m))
        print("| " + " | ".join([m] + row(m, r)) + " |")
    return results
