"""The learning-curve figure of a training run's metrics log (critic loss, mean Q, episode outcomes)."""

from __future__ import annotations

from pathlib import Path

from .io import save_figure
from .reach_avoid.jsonl import read_jsonl

__all__ = ["plot_learning_curve"]


def plot_learning_curve(log: Path, png: Path, title: str) -> None:
    """Plot the records of `log` into `png` (atomically); nothing for an empty log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = read_jsonl(log)
    if not recs:
        return
    steps = [r["grad_steps"] for r in recs]
    fig, axs = plt.subplots(1, 3, figsize=(12, 3.2))
    axs[0].plot(steps, [r["critic_loss"] for r in recs])
    axs[0].set_yscale("log")
    axs[0].set_title("critic loss")
    axs[1].plot(steps, [r.get("q_mean") for r in recs])
    axs[1].set_title("mean Q (≤ 0: safe and reaching)")
    for key, label in (
        ("train_success_frac", "training episodes reached"),
        ("train_failure_frac", "training episodes failed"),
        ("success_vs_current", "eval vs current adversary"),
        ("success_vs_leaderboard_min", "eval vs strongest leaderboard adversary"),
        ("timeout_vs_current", "eval timeouts vs current adversary"),
    ):
        pts = [(s, r[key]) for s, r in zip(steps, recs) if r.get(key) is not None]
        if pts:
            axs[2].plot(*zip(*pts), label=label)
    axs[2].set_title("episode outcomes")
    axs[2].legend()
    for ax in axs:
        ax.set_xlabel("gradient steps")
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, png, dpi=100)
