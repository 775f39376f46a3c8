"""Does a policy's own game see its collisions coming? An imagined rollout at every step, measured.

Each policy is rolled out directly (as the paper deploys it) against a simulated human. At every
control step the rollout shield's check is run without acting on it
(`slide.deploy.RolloutShieldFilter.imagined_margin`): 1 s of the policy against its own trained
adversary, in the game's admissible box at that state, with the belief held, starting from the
torque the policy just chose. The script counts how many of the real collisions that check flagged
in the second before them, how early, and how often it flags in trials that completed.

    python experiments/imagined_collision_check.py --scene capable-human-14 --methods slide --policy-dir slide=runs/sh14/slide
"""

from __future__ import annotations

import numpy as np
from policy_checks import policy_check_setup, run_policy_checks

from comparisons.evaluate import Trials, run_closed_loop
from slide.deploy import GameTracker, RolloutShieldFilter, policy_controller
from slide.policy_io import load_policy
from slide.scene import OBS_DIM, Scene


def flag_summary(
    flags: np.ndarray,
    active: np.ndarray,
    collision: np.ndarray,
    completion: np.ndarray,
    end_step: np.ndarray,
    window: int,
) -> dict[str, float]:
    """From per-step flags (T, B) of the imagined rollout failing: the share of collisions flagged in
    the `window` steps before them, the median steps from a collision trial's first flag to its end,
    the share of completed trials ever flagged, and the share of running steps flagged."""
    on = flags & active
    steps = np.arange(on.shape[0])[:, None]
    recent = on & (steps >= end_step[None] - window) & (steps < end_step[None])
    col = np.flatnonzero(collision)
    lead = [int(end_step[i] - np.argmax(on[:, i])) for i in col if on[:, i].any()]
    return {
        "collisions": int(col.size),
        "collisions_flagged_before": float(recent[:, col].any(0).mean()) if col.size else 0.0,
        "median_lead_steps": float(np.median(lead)) if lead else float("nan"),
        "completed_trials_flagged": float(on[:, completion].any(0).mean()) if completion.any() else 0.0,
        "running_steps_flagged": float(on.sum() / max(active.sum(), 1)),
    }


def measure(
    method: str, scene: Scene, trials: Trials, human: str, policy_dir: str | None, window_s: float = 1.0
) -> dict[str, float]:
    """One policy's direct rollouts with the imagined check run (not acted on) at every step."""
    solver, game = load_policy(method, policy_dir, scene.config)
    controller = policy_controller(solver, game)
    check = RolloutShieldFilter(solver, GameTracker(game))  # only its imagined_margin, on the state the policy acted on
    flags, running = [], []

    def on_step(k, x, u_robot, u_human, active):
        state = controller.game_state
        low, high = game.adversary_box(state)
        belief = game.observe(state)[:, OBS_DIM:]
        worst = check.imagined_margin(x, u_robot.double(), belief, low, high)
        flags.append((worst > 0).numpy())
        running.append(active.numpy())

    out = run_closed_loop(scene, controller, human, trials, progress=False, on_step=on_step)
    window = int(round(window_s / scene.config.dt))
    res = flag_summary(np.stack(flags), np.stack(running), out.collision, out.completion, out.end_step, window)
    return res | {"collision_rate": float(out.collision.mean()), "completion_rate": float(out.completion.mean())}


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    check = policy_check_setup(__doc__.splitlines()[0], argv)
    columns = [
        "Method",
        "Collisions",
        "Flagged in the last 1 s",
        "Median lead (steps)",
        "Completed trials flagged",
        "Running steps flagged",
    ]
    return run_policy_checks(
        check,
        measure,
        columns,
        lambda m, r: [
            f"{100 * r['collision_rate']:.1f}% ({r['collisions']})",
            f"{100 * r['collisions_flagged_before']:.0f}%",
            f"{r['median_lead_steps']:.0f}",
            f"{100 * r['completed_trials_flagged']:.0f}%",
            f"{100 * r['running_steps_flagged']:.1f}%",
        ],
    )


if __name__ == "__main__":
    main()
