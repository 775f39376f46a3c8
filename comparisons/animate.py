"""`slide animate`: one closed-loop trial as a GIF (or MP4), from the same loop as `slide evaluate`.

The trial is trial K of `Trials.sample(scene, trials, seed)` run through `run_closed_loop`, exactly as
`slide evaluate --trials N --seed S` runs it (the starts and the humans' noise depend on the batch
size, so the same N gives the same trial). Each frame is one control step (`slide.render`): both arms
as capsules, the objects, the human's current goal ringed in red, the robot's belief where the method
has one (its predictor's modes: the human's end effector at the horizon end, sized by weight), and the
robot orange on steps where its filter intervened, brown where the filter's fallback acted (read from
the controller's `last_report`; a method without a filter is always grey). The last frame is the
state the trial ended in.
"""

from __future__ import annotations

import argparse
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slide.scene import OBS_DIM, Scene

from .cli_args import Output, check_outputs, positive_int, seed_int
from .evaluate import Outcomes, Trials, run_closed_loop

__all__ = ["TrialFrames", "record_trial", "write_animation", "animate_args", "animate_run", "FORMATS"]

FORMATS = (".gif", ".mp4")


@dataclass
class TrialFrames:
    """What each frame of one trial shows (T + 1 frames for a trial that ended after T steps)."""

    states: np.ndarray  # (T + 1, 8)
    human_goals: np.ndarray  # (T + 1,)
    robot: list[str]  # (T + 1,) slide.render.ROBOT_COLOURS keys: what the filter did at that state
    beliefs: list[np.ndarray | None]  # (T + 1,) (K, 3) rows (x, y, weight), or None
    outcome: str


def _belief_tracker(controller):
    """The controller's first game tracker whose observation carries a belief, or None."""
    for tracker in getattr(controller, "trackers", ()):
        if int(tracker.game.obs_dim) > OBS_DIM:
            return tracker
    return None


def _outcome(out: Outcomes, k: int, dt: float) -> str:
    if out.collision[k]:
        return f"collision at {out.end_step[k] * dt:.1f} s"
    if out.completion[k]:
        return f"reached at {out.end_step[k] * dt:.1f} s"
    return "timeout"


def record_trial(scene: Scene, controller, human: str, trials: Trials, k: int) -> TrialFrames:
    """Run the batch as `slide evaluate` does and keep trial k's frames."""
    n = trials.states.shape[0]
    if not 0 <= k < n:
        raise ValueError(f"--trial must lie in [0, {n - 1}] (--trials {n}), got {k}")
    robot: list[str] = []
    beliefs: list[np.ndarray | None] = []

    def on_step(step, x, u_r, u_h, active):
        if not active[k]:
            return
        report = getattr(controller, "last_report", None)
        if report is None:
            robot.append("nominal")
        else:
            robot.append(
                "fallback" if report.fallback_used[k] else ("intervened" if report.intervened[k] else "nominal")
            )
        tracker = _belief_tracker(controller)
        beliefs.append(None if tracker is None else tracker.observation()[k, OBS_DIM:].view(-1, 3).numpy().copy())

    out = run_closed_loop(scene, controller, human, trials, record=True, progress=False, on_step=on_step)
    end = int(out.end_step[k])
    return TrialFrames(
        out.trajectory["state"][k, : end + 1],
        out.trajectory["human_goal"][k, : end + 1],
        robot + ["nominal"],  # the final state: no action taken there
        beliefs + [None],
        _outcome(out, k, scene.config.dt),
    )


def write_animation(
    scene: Scene, frames: TrialFrames, path: str | Path, label: str, size: tuple[int, int] = (480, 400), fps: int = 10
) -> int:
    """Write the frames as a GIF (Pillow) or an MP4 (ffmpeg) at `fps`; returns the frame count."""
    from matplotlib import animation

    from slide.render import SceneArtist, offscreen_figure

    path = Path(path)
    writer = animation.PillowWriter(fps=fps) if path.suffix.lower() == ".gif" else animation.FFMpegWriter(fps=fps)
    fig = offscreen_figure(*size)
    artist = SceneArtist(fig.add_subplot(), scene)
    n, dt = len(frames.states), scene.config.dt

    def draw(i: int) -> list:
        status = {"intervened": ", filter intervened", "fallback": ", filter fallback"}.get(frames.robot[i], "")
        end = f" - {frames.outcome}" if i == n - 1 else ""
        title = f"{label}\nt = {i * dt:.1f} s, human goal {int(frames.human_goals[i])}{status}{end}"
        return artist.update(frames.states[i], int(frames.human_goals[i]), frames.beliefs[i], frames.robot[i], title)

    draw(n - 1)  # the longest title, so that the layout leaves room for it
    with warnings.catch_warnings():  # a tiny frame keeps matplotlib's default margins
        warnings.filterwarnings("ignore", "Tight layout not applied")
        fig.tight_layout()
    animation.FuncAnimation(fig, draw, frames=n, blit=False).save(str(path), writer=writer)
    return n


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels, e.g. 480x400, got {text!r}") from None
    if min(w, h) < 64:
        raise argparse.ArgumentTypeError(f"each side must be at least 64 pixels, got {text!r}")
    return w, h


def animate_args(p: argparse.ArgumentParser) -> None:
    from .cmd_predictors import scene_arg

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

    from slide.config import scene_config
    from slide.humans import check_human_kind

    from .methods import DISPLAY, build, parse_methods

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
