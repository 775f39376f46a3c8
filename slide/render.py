"""Drawing the tabletop scene: both arms as capsules, the objects, the human's goal, the robot's belief.

One `SceneArtist` owns the matplotlib artists of one axes and redraws them in place for each frame,
so the Gymnasium environment's `render()` and `slide animate`'s frames are the same picture. The
robot is drawn grey, orange on a step where its safety filter intervened and brown where the filter's
fallback produced the action; the human is red, its current goal ringed in red; the robot's belief
(per predicted mode, the human's end effector at the horizon end, sized by the mode's weight) is purple.
`rgb_array` draws into an off-screen Agg canvas (no display and no pyplot needed).
"""

from __future__ import annotations

import numpy as np
import torch

from .config import CLASS_NAMES
from .scene import Scene

__all__ = ["OBJECT_COLOURS", "ROBOT_COLOURS", "SceneArtist", "capsule_outlines", "offscreen_figure", "rgb_array"]

OBJECT_COLOURS = ("goldenrod", "tab:blue", "tab:orange", "tab:cyan")
# the robot's colour by what its filter did at that step
ROBOT_COLOURS = {"nominal": "tab:gray", "intervened": "tab:orange", "fallback": "tab:brown"}
HUMAN_COLOUR = "tab:red"
BELIEF_COLOUR = "tab:purple"


def capsule_outlines(start: np.ndarray, end: np.ndarray, radius: float, points: int = 12) -> np.ndarray:
    """Closed outlines (..., 2 * points, 2) of capsules around segments start -> end (..., 2):
    a half circle of `radius` around each end, joined by the two straight sides."""
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    d = end - start
    heading = np.arctan2(d[..., 1], d[..., 0])[..., None]  # (..., 1)
    half = np.linspace(-np.pi / 2, np.pi / 2, points)  # a half turn, facing along the segment
    around_end = heading + half
    around_start = heading + half + np.pi
    ring = np.concatenate([around_end, around_start], axis=-1)  # (..., 2 * points)
    centre = np.concatenate(
        [np.repeat(end[..., None, :], points, -2), np.repeat(start[..., None, :], points, -2)], axis=-2
    )
    return centre + radius * np.stack([np.cos(ring), np.sin(ring)], axis=-1)


def offscreen_figure(width: int, height: int, dpi: int = 100):
    """A matplotlib Figure on an Agg canvas of exactly width x height pixels (no pyplot, no window)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def rgb_array(fig) -> np.ndarray:
    """The figure's pixels as an (H, W, 3) uint8 array (a copy)."""
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


class SceneArtist:
    """The scene's artists on one axes, updated in place by `update` for each frame."""

    def __init__(self, ax, scene: Scene, title: bool = True):
        from matplotlib.patches import Circle, Polygon

        self.ax, self.scene, self.show_title = ax, scene, title
        c = scene.config
        for k, ((x, y), cls) in enumerate(zip(c.objects, c.object_classes)):
            marker = "o" if CLASS_NAMES[cls] == "mug" else "s"
            ax.scatter([x], [y], s=90, marker=marker, color=OBJECT_COLOURS[k % 4], edgecolor="k", zorder=5)
            ax.annotate(f"{k}", (x, y), xytext=(0, -14), textcoords="offset points", ha="center", fontsize=7)
        self.robot = [ax.add_patch(Polygon(np.zeros((3, 2)), closed=True, zorder=6)) for _ in range(2)]
        self.human = [ax.add_patch(Polygon(np.zeros((3, 2)), closed=True, zorder=6)) for _ in range(2)]
        for patch in self.human:
            patch.set_facecolor(HUMAN_COLOUR)
        for patch in self.robot + self.human:
            patch.set_alpha(0.85)
            patch.set_edgecolor("k")
        self.goal_ring = ax.add_patch(
            Circle((0, 0), 0.06, fill=False, edgecolor=HUMAN_COLOUR, lw=2, ls="--", zorder=6.5, visible=False)
        )
        self.belief = ax.scatter(np.zeros(0), np.zeros(0), s=[], color=BELIEF_COLOUR, alpha=0.7, zorder=7)
        self.title = ax.set_title("", fontsize=8)
        self._background = None  # the static pixels, once `frame` has drawn them
        ax.set_aspect("equal")
        ax.set_xlim(-0.8, 0.8)  # the table and both arms at full reach
        ax.set_ylim(-0.3, 1.2)
        ax.set_xlabel("x (m)", fontsize=8)
        ax.set_ylabel("y (m)", fontsize=8)
        ax.tick_params(labelsize=7)

    def update(
        self,
        state: np.ndarray,
        human_goal: int | None = None,
        belief: np.ndarray | None = None,
        robot: str = "nominal",
        title: str = "",
    ) -> list:
        """Draw the joint state (8,); the human's goal object index; the belief (K, 3) as
        (x, y, weight) rows; the robot coloured by `robot` (a key of ROBOT_COLOURS). Returns the artists."""
        if robot not in ROBOT_COLOURS:
            raise ValueError(f"robot must be one of {', '.join(ROBOT_COLOURS)}, got {robot!r}")
        x = torch.as_tensor(np.asarray(state, dtype=float).reshape(1, -1))
        c = self.scene.config
        for patches, links, radius in zip(
            (self.robot, self.human), self.scene.links(x), (c.robot.link_radius, c.human.link_radius)
        ):
            outlines = capsule_outlines(links[0, :, 0].numpy(), links[0, :, 1].numpy(), radius)
            for patch, outline in zip(patches, outlines):
                patch.set_xy(outline)
        for patch in self.robot:
            patch.set_facecolor(ROBOT_COLOURS[robot])
        self.goal_ring.set_visible(human_goal is not None)
        if human_goal is not None:
            self.goal_ring.set_center(tuple(c.objects[int(human_goal)]))
        b = np.zeros((0, 3)) if belief is None else np.asarray(belief, dtype=float).reshape(-1, 3)
        self.belief.set_offsets(b[:, :2])
        self.belief.set_sizes(10 + 120 * np.clip(b[:, 2], 0.0, 1.0))
        if self.show_title:
            self.title.set_text(title)
        return self.dynamic

    @property
    def dynamic(self) -> list:
        """The artists `update` changes."""
        return [*self.robot, *self.human, self.goal_ring, self.belief, self.title]

    def frame(self) -> np.ndarray:
        """The figure's pixels (H, W, 3) uint8 after `update`, drawing only what changes: the static
        parts (axes, ticks, objects) are drawn once and kept (matplotlib blitting). The figure must be
        this artist's alone and not be resized; the picture is the one a full draw gives."""
        canvas = self.ax.figure.canvas
        if self._background is None:
            for a in self.dynamic:
                a.set_animated(True)  # left out of full draws from now on: `frame` draws them
            canvas.draw()
            self._background = canvas.copy_from_bbox(self.ax.figure.bbox)
        canvas.restore_region(self._background)
        for a in self.dynamic:
            self.ax.draw_artist(a)
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()
