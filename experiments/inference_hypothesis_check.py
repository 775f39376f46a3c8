"""Does the human keep to the inferred bound? The inference hypothesis (paper Eq. 5), measured.

Marginal-RA and SLIDE are trained against an adversary boxed by the predictor's inferred bound, so
their guarantee holds only while the real human's torque stays inside it. This script rolls each
policy out against a simulated human, asks the policy's own game for the bound at every step (as
the policy sees it), and counts the steps where the human's torque left it on some joint, and how
many collisions followed such a step within the last second. Robust-RA's box is the human's whole
torque box, which the human's torque never leaves (its reference row).

    python experiments/inference_hypothesis_check.py --seed 1
    python experiments/inference_hypothesis_check.py --methods slide --policy-dir slide=runs/fr/slide-s1
"""

from __future__ import annotations

import numpy as np
import torch
from policy_checks import policy_check_setup, run_policy_checks

from comparisons.evaluate import Trials, run_closed_loop
from slide.deploy import policy_controller
from slide.policy_io import load_policy
from slide.scene import Scene


def outside_bound(u: torch.Tensor, low: torch.Tensor, high: torch.Tensor, tol: float = 1e-6) -> torch.Tensor:
    """(B,) bool: the torque u (B, J) lies outside the box [low, high] on at least one joint."""
    return ((u < low - tol) | (u > high + tol)).any(dim=1)


def violation_summary(
    outside: np.ndarray, active: np.ndarray, collision: np.ndarray, end_step: np.ndarray, window: int
) -> dict[str, float]:
    """From per-step flags (T, B) of a trial's human leaving the bound while the trial ran: the share
    of running steps outside it, of trials with any such step, and of collisions with one in the
    `window` steps before the collision."""
    out = outside & active
    steps = np.arange(out.shape[0])[:, None]
    recent = out & (steps >= end_step[None] - window) & (steps < end_step[None])
    n_col = int(collision.sum())
    return {
        "steps_outside": float(out.sum() / max(active.sum(), 1)),
        "trials_outside": float(out.any(0).mean()),
        "collisions": n_col,
        "collisions_after_outside": float(recent.any(0)[collision].mean()) if n_col else 0.0,
    }


def measure(
    method: str, scene: Scene, trials: Trials, human: str, policy_dir: str | None, window_s: float = 1.0
) -> dict[str, float]:
    """One policy's rollouts with the bound it was shown at every step (see violation_summary)."""
    solver, game = load_policy(method, policy_dir, scene.config)
    controller = policy_controller(solver, game)
    flags, running = [], []

    def on_step(k, x, u_robot, u_human, active):
        lo, hi = game.adversary_box(controller.game_state)  # the bound the policy was shown at x
        flags.append(outside_bound(u_human.float(), lo, hi).numpy())
        running.append(active.numpy())

    out = run_closed_loop(scene, controller, human, trials, progress=False, on_step=on_step)
    window = int(round(window_s / scene.config.dt))
    res = violation_summary(np.stack(flags), np.stack(running), out.collision, out.end_step, window)
    return res | {"collision_rate": float(out.collision.mean()), "completion_rate": float(out.completion.mean())}


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    check = policy_check_setup(__doc__.splitlines()[0], argv)
    columns = [
        "Method",
        "Collisions",
        "Running steps with the human outside the bound",
        "Trials with any",
        "Collisions with one in the last 1 s",
    ]
    return run_policy_checks(
        check,
        measure,
        columns,
        lambda m, r: [
            f"{100 * r['collision_rate']:.1f}% ({r['collisions']})",
            f"{100 * r['steps_outside']:.1f}%",
            f"{100 * r['trials_outside']:.1f}%",
            f"{100 * r['collisions_after_outside']:.0f}%",
        ],
    )


if __name__ == "__main__":
    main()
