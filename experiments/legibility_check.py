"""Does the simulated human read each method's goal? A diagnostic for issue 6's headline.

The influenceable human infers the robot's goal by comparing its torque with the nominal law's
torque toward each object, and yields (switches to the robot's least likely goal) when that goal
shares the class of its own. This script measures, per method over the same paired trials, how
often the human ends up heading to the very object the robot is at when the trial ends (reached
or collided), how often it switched, and the collision rate in each case.

    python experiments/legibility_check.py --methods nosafety,robust-ra,marginal-ra,slide --trials 1000 --seed 0

`--inference velocity` swaps, for this diagnostic only, the human's likelihood for one that does
not depend on the robot's controller: a Boltzmann model on the direction of the robot's
end-effector velocity, log P(v | g) = β·(|v|/v_ref)·cos∠(v, g − ee), with β = 4, v_ref = 0.3 m/s
(capped at 1). The policies were trained against the torque-reading human, so this only tests
whether that human's misreading is what makes the learned policies illegible.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from comparisons.evaluate import Trials, run_closed_loop
from comparisons.methods import DISPLAY, build, parse_methods
from slide.humans import SimulatedHuman
from slide.scene import Scene

BETA, V_REF = 4.0, 0.3


def velocity_likelihoods(self: SimulatedHuman, x: torch.Tensor, u_robot: torch.Tensor) -> torch.Tensor:
    """Log P(robot end-effector velocity | goal g), (B, G): controller-agnostic goal reading."""
    _, v = self.scene.robot.point_velocities(x[:, :4])
    ee = self.scene.robot.points(x[:, :4])[2]
    to_goal = self.scene.objects[None] - ee[:, None]  # (B, G, 2)
    cos = (to_goal * v[:, None]).sum(-1) / (to_goal.norm(dim=-1) * v.norm(dim=-1, keepdim=True) + 1e-9)
    return BETA * (v.norm(dim=-1, keepdim=True) / V_REF).clamp(max=1.0) * cos


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--methods", default="nosafety,robust-ra,marginal-ra,slide")
    p.add_argument("--trials", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--inference",
        choices=("torque", "velocity"),
        default="torque",
        help="how the simulated human reads the robot's goal (torque: the project's model)",
    )
    a = p.parse_args()
    torch.set_num_threads(1)
    if a.inference == "velocity":
        SimulatedHuman.goal_likelihoods = velocity_likelihoods  # this process only
    scene = Scene()
    trials = Trials.sample(scene, a.trials, a.seed)
    rows = [
        "| Method | Collision | Human ends on the robot's object | Collision then / otherwise | Human switched |",
        "|---|---|---|---|---|",
    ]
    for m in parse_methods(a.methods):
        out = run_closed_loop(scene, build(m, scene), "influenceable", trials, record=True, progress=False)
        idx = np.arange(a.trials)
        x_end = torch.as_tensor(out.trajectory["state"][idx, out.end_step])
        robot_obj = scene.object_distances(scene.robot.points(x_end[:, :4])[2]).argmin(1).numpy()
        same = robot_obj == out.trajectory["human_goal"][idx, out.end_step]
        c = out.collision
        then = c[same].mean() if same.any() else float("nan")
        other = c[~same].mean() if (~same).any() else float("nan")
        rows.append(
            f"| {DISPLAY[m]} | {100 * c.mean():.1f}% | {100 * same.mean():.1f}% | "
            f"{100 * then:.1f}% / {100 * other:.1f}% | {100 * (out.human_switches > 0).mean():.1f}% |"
        )
    print(f"Influenceable human ({a.inference} goal inference), {a.trials} paired trials, seed {a.seed}.\n")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
