"""Wrap your own controller in the SSA safety filter and watch its reports in a closed loop.

A user's controller (a joint PD toward a pose reaching across the table, blind to the human) drives the robot
arm of the tabletop scene against simulated humans; the tuned SSA (as `slide evaluate --methods ssa`
builds it) filters every action. Each step prints, per episode, whether the filter intervened, its
safety index max φ (φ >= 0: inside the index's unsafe set) and its solver status; at the end, how
often it intervened and whether any episode collided.

    python examples/wrap_a_controller.py            # 4 episodes, 3 s
    python examples/wrap_a_controller.py --quick    # 2 episodes, 0.5 s
"""

import argparse

import numpy as np
import torch

from safefilters.interface import Filtered
from safefilters.ssa import SSAConfig, SSAFilter
from slide.humans import SimulatedHuman
from slide.scene import Scene


def my_controller(state: np.ndarray) -> np.ndarray:
    """A joint PD to a pose reaching past the objects into the human's side, (B, 8) -> (B, 2)."""
    q, qd = state[:, :2], state[:, 2:4]
    return 15.0 * (np.array([1.2, 0.2]) - q) - 3.0 * qd


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="2 episodes of 5 steps")
    a = p.parse_args()
    episodes, steps = (2, 5) if a.quick else (4, 30)

    scene = Scene()
    c = scene.config  # the human arm is the obstacle: its joint state is in columns 4:8
    ssa = SSAFilter(c.robot, c.human, SSAConfig(), robot_columns=(0, 1, 2, 3), obstacle_columns=(4, 5, 6, 7))
    safe = Filtered(my_controller, ssa)

    gen = torch.Generator().manual_seed(0)
    x, goals = scene.sample_starts(episodes, gen)
    human = SimulatedHuman(scene, "influenceable", goals, gen)
    interventions, collided = 0, np.zeros(episodes, bool)
    for k in range(steps):
        u = safe(x.numpy())  # the filtered torques, (B, 2), always finite and inside the robot's box
        report = safe.last_report
        flags = " ".join(
            f"[{'INTERVENED' if i else 'kept'} phi={v:+.3f} {s}]"
            for i, v, s in zip(report.intervened, report.safety_value, report.solver_status)
        )
        print(f"t={k * c.dt:.1f}s {flags}")
        interventions += int(report.intervened.sum())
        u_r = torch.as_tensor(u)
        u_h = human.act(x)
        x_next = scene.step(x, u_r, u_h)
        human.observe(x, u_r, x_next=x_next)
        x = x_next
        collided |= (scene.failure_margin(x) > 0).numpy()
    print(f"the SSA intervened on {interventions} of {episodes * steps} steps; collisions: {int(collided.sum())}")


if __name__ == "__main__":
    main()
