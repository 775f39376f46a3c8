"""Closed-loop figures: rollouts of the learned methods from one initial condition (paper Fig. 5) and
SLIDE against a stubborn human with the CBP's modes (Fig. 6). The trial shown is chosen by a
stated rule, never by hand, and written beside the figure."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from comparisons.evaluate import Outcomes
from comparisons.methods import DISPLAY
from slide.config import CLASS_NAMES
from slide.io import atomic_write_text, save_figure
from slide.scene import Scene

OBJECT_COLOURS = ("goldenrod", "tab:blue", "tab:orange", "tab:cyan")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_scene(ax, scene: Scene) -> None:
    c = scene.config
    for k, ((x, y), cls) in enumerate(zip(c.objects, c.object_classes)):
        marker = "o" if CLASS_NAMES[cls] == "mug" else "s"
        ax.scatter(
            [x],
            [y],
            s=140,
            marker=marker,
            color=OBJECT_COLOURS[k],
            edgecolor="k",
            zorder=5,
            label=f"{k}: {CLASS_NAMES[cls]}",
        )
    ax.set_aspect("equal")
    ax.set_xlim(-0.75, 0.75)
    ax.set_ylim(-0.1, 1.0)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def draw_arms(ax, scene: Scene, states: np.ndarray, every: int = 5) -> None:
    """Arm snapshots every `every` steps (fading in with time) and both end-effector paths."""
    x = torch.as_tensor(states)
    r, h = scene.links(x)
    n = len(states)
    for k in list(range(0, n, every)) + [n - 1]:
        a = 0.15 + 0.85 * k / max(n - 1, 1)
        for links, colour in ((r, "tab:gray"), (h, "tab:red")):
            pts = torch.cat([links[k, 0], links[k, 1, 1:]]).numpy()
            ax.plot(pts[:, 0], pts[:, 1], "-o", color=colour, alpha=a, lw=3, ms=3)
    er, eh = scene.end_effectors(x)
    ax.plot(er[:, 0], er[:, 1], color="k", lw=1)
    ax.plot(eh[:, 0], eh[:, 1], color="darkred", lw=1)


def _trajectory(out: Outcomes, i: int) -> tuple[np.ndarray, np.ndarray]:
    end = int(out.end_step[i])
    return out.trajectory["state"][i, : end + 1], out.trajectory["human_goal"][i, : end + 1]


def fig5_rollouts(scene: Scene, outs: dict[str, Outcomes], path: Path, provenance: str) -> int:
    """Each method's rollout from the trial where all complete and SLIDE gains most over the slowest."""
    dt = scene.config.dt
    names = list(outs)
    done = np.all([o.completion for o in outs.values()], axis=0)
    times = np.stack([o.end_step for o in outs.values()])
    gain = times.max(0) - (outs["slide"].end_step if "slide" in outs else times.min(0))
    gain = np.where(done, gain, -1)
    i = int(np.argmax(gain))
    plt = _plt()
    fig, axs = plt.subplots(1, len(names), figsize=(4.2 * len(names), 4.2), squeeze=False)
    for ax, name in zip(axs[0], names):
        states, goals = _trajectory(outs[name], i)
        draw_scene(ax, scene)
        draw_arms(ax, scene, states)
        switches = [f"{k * dt:.1f} s: -> {g}" for k, g in enumerate(goals[1:], 1) if g != goals[k - 1]]
        ax.set_title(
            f"{DISPLAY.get(name, name)}: {outs[name].describe(i, dt)}\nhuman goal {goals[0]}"
            + (f", switches {'; '.join(switches)}" if switches else ""),
            fontsize=9,
        )
    axs[0][0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"Closed loop from one initial condition (trial {i}); robot grey, human red")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    atomic_write_text(
        path.with_suffix(".md"),
        "\n".join(
            [
                "# Fig. 5: closed-loop rollouts from one initial condition",
                "",
                f"![rollouts]({path.name})",
                "",
                f"Trial {i} of the Table I batch (influenceable human). Rule: among trials every shown method "
                "completes, the one where SLIDE's completion time is furthest below the slowest method's.",
                "",
                provenance,
                "",
            ]
        ),
    )
    return i


def fig6_stubborn(scene: Scene, out: Outcomes, path: Path, provenance: str) -> int | None:
    """SLIDE against a stubborn human, with the CBP's predicted modes along the way."""
    from slide.belief_games import BeliefGame

    dt = scene.config.dt
    ok = np.flatnonzero(out.completion)
    if ok.size == 0:
        return None
    # rule: a completed trial where SLIDE ends at an object other than the one nearest it after 0.5 s
    # (it changed its mind), else the longest completed one
    states = out.trajectory["state"]
    early = torch.as_tensor(states[ok, min(5, states.shape[1] - 1)])
    final = torch.as_tensor(states[ok, out.end_step[ok]])
    near = lambda x: scene.object_distances(scene.end_effectors(x)[0]).argmin(1).numpy()  # noqa: E731
    changed = ok[near(early) != near(final)]
    i = int(changed[np.argmax(out.end_step[changed])]) if changed.size else int(ok[np.argmax(out.end_step[ok])])
    traj, goals = _trajectory(out, i)
    game = BeliefGame.for_method("slide")
    gstate, modes = None, []
    for x in torch.as_tensor(traj):
        gstate = game.track(gstate, x[None])
        modes.append(game.observe(gstate)[0, 24:].view(5, 3).numpy())
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 5))
    draw_scene(ax, scene)
    draw_arms(ax, scene, traj)
    for k in range(0, len(modes), 3):
        m = modes[k]
        ax.scatter(m[:, 0], m[:, 1], s=10 + 60 * m[:, 2], color="tab:purple", alpha=0.2 + 0.6 * k / len(modes))
    ax.set_title(
        f"SLIDE vs stubborn human (goal {goals[0]}): {out.describe(i, dt)}\n"
        "purple: CBP mode end points (size = weight)",
        fontsize=9,
    )
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    atomic_write_text(
        path.with_suffix(".md"),
        "\n".join(
            [
                "# Fig. 6: SLIDE against a stubborn (non-influenceable) human",
                "",
                f"![stubborn]({path.name})",
                "",
                f"Trial {i} of the Table IV stubborn batch. Rule: a completed trial whose final object differs from "
                "the one nearest the robot after 0.5 s (SLIDE changed its mind), the longest such; else the longest "
                "completed trial.",
                "",
                provenance,
                "",
            ]
        ),
    )
    return i
