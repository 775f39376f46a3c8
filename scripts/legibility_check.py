"""Does the simulated human read each method's goal? A diagnostic for issue 6's headline.

The influenceable human infers the robot's goal by comparing its torque with the nominal law's
torque toward each object, and yields (switches to the robot's least likely goal) when that goal
shares the class of its own. This script measures, per method over the same paired trials, how
often the human ends up heading to the very object the robot is at when the trial ends (reached
or collided), how often it switched, and the collision rate in each case.

    python scripts/legibility_check.py --methods nosafety,robust-ra,marginal-ra,slide --trials 1000 --seed 0
"""
from __future__ import annotations

import argparse

import numpy as np
import torch

from comparisons.evaluate import Trials, run_closed_loop
from comparisons.methods import DISPLAY, build, parse_methods
from slide.scene import Scene


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--methods", default="nosafety,robust-ra,marginal-ra,slide")
    p.add_argument("--trials", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    torch.set_num_threads(1)
    scene = Scene()
    trials = Trials.sample(scene, a.trials, a.seed)
    rows = ["| Method | Collision | Human ends on the robot's object | Collision then / otherwise | Human switched |",
            "|---|---|---|---|---|"]
    for m in parse_methods(a.methods):
        out = run_closed_loop(scene, build(m, scene), "influenceable", trials, record=True, progress=False)
        idx = np.arange(a.trials)
        x_end = torch.as_tensor(out.trajectory["state"][idx, out.end_step])
        robot_obj = scene.object_distances(scene.robot.points(x_end[:, :4])[2]).argmin(1).numpy()
        same = robot_obj == out.trajectory["human_goal"][idx, out.end_step]
        c = out.collision
        then = c[same].mean() if same.any() else float("nan")
        other = c[~same].mean() if (~same).any() else float("nan")
        rows.append(f"| {DISPLAY[m]} | {100 * c.mean():.1f}% | {100 * same.mean():.1f}% | "
                    f"{100 * then:.1f}% / {100 * other:.1f}% | {100 * (out.human_switches > 0).mean():.1f}% |")
    print(f"Influenceable human, {a.trials} paired trials, seed {a.seed}.\n")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
