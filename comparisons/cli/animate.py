"""`slide animate`: one closed-loop trial as a GIF (or MP4); the recording is `comparisons.reports.animate`."""

from __future__ import annotations

import argparse
from pathlib import Path

from comparisons.cli.args import Output, check_outputs, positive_int, seed_int
from comparisons.evaluate import Trials
from comparisons.reports.animate import FORMATS, record_trial, write_animation
from slide.scene import Scene

__all__ = ["animate_args", "animate_run"]


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels, e.g. 480x400, got {text!r}") from None
    if min(w, h) < 64:
        raise argparse.ArgumentTypeError(f"each side must be at least 64 pixels, got {text!r}")
    return w, h


def animate_args(p: argparse.ArgumentParser) -> None:
    from comparisons.cli.predictors import scene_arg

    p.add_argument("--method", default="slide", help="one method name (as in slide evaluate --methods)")
    p.add_argument("--human", default="influenceable", help="influenceable | stubborn | adversarial")
    p.add_argument("--seed", type=seed_int, default=0, help="the evaluation seed (slide evaluate --seed)")
    p.add_argument("--trial", type=int, default=0, help="which trial of the batch, from 0")
    p.add_argument(
        "--trials", type=positive_int, default=1000, help="the batch the trial is drawn from (slide evaluate --trials)"
    )
    p.add_argument("--out", required=True, help="the animation: .gif (Pillow) or .mp4 (needs ffmpeg)")
    p.add_argument("--size", type=_size, default=(480, 400), help="frame size WIDTHxHEIGHT in pixels")
    p.add_argument("--fps", type=positive_int, default=10, help="frames per second (10: real time)")
    p.add_argument("--policy-dir", default=None, metavar="DIR", help="load a learned method's checkpoint from DIR")
    scene_arg(p)


def animate_run(a: argparse.Namespace) -> None:
    from matplotlib import animation

    from comparisons.methods import DISPLAY, build, parse_methods
    from slide.config import scene_config
    from slide.humans import check_human_kind

    names = parse_methods(a.method)
    if len(names) != 1:
        raise ValueError(f"--method takes one method, got {a.method!r}")
    method = names[0]
    check_human_kind(a.human)
    if not 0 <= a.trial < a.trials:
        raise ValueError(f"--trial must lie in [0, {a.trials - 1}] (--trials {a.trials}), got {a.trial}")
    suffix = Path(a.out).suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"--out {a.out}: give a .gif or .mp4 path")
    if suffix == ".mp4" and not animation.writers.is_available("ffmpeg"):
        raise ValueError(f"--out {a.out}: an .mp4 needs ffmpeg on PATH (not found); give a .gif path instead")
    with check_outputs([Output("--out", a.out)]):
        scene = Scene(scene_config(a.scene))
        controller = build(method, scene, a.policy_dir)
        frames = record_trial(scene, controller, a.human, Trials.sample(scene, a.trials, a.seed), a.trial)
        label = f"{DISPLAY.get(method, method)} vs {a.human} human, seed {a.seed}, trial {a.trial}"
        n = write_animation(scene, frames, a.out, label, a.size, a.fps)
    print(f"wrote {a.out}: {n} frames, {frames.outcome}")
