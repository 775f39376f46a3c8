"""One closed-loop trial as a GIF (or MP4), from the same loop as `slide evaluate`.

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

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from comparisons.evaluate import Trials, run_closed_loop
from slide.scene import OBS_DIM, Scene

__all__ = ["TrialFrames", "record_trial", "write_animation", "FORMATS"]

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
        out.describe(k, scene.config.dt),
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
