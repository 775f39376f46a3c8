"""Deploy the shipped SLIDE policy as a safety filter around the nominal controller, closed loop.

The learned policy reads the game state (for SLIDE's belief game, the last second of motion) from one
`GameTracker`, advanced once per step by `Tracking`. The nominal controller (computed torque to the
closest object) is kept while SLIDE's value says it is safe; otherwise the SLIDE policy acts. A few
episodes run against simulated influenceable humans; each step prints how many episodes the filter
handed to the policy, and the end says how each episode finished.

    python examples/deploy_shipped_policy.py            # 8 episodes, up to 4 s
    python examples/deploy_shipped_policy.py --quick    # 2 episodes, 3 steps
"""

import argparse

import numpy as np
import torch

from safefilters.interface import Filtered
from slide.deploy import GameTracker, LearnedValueFilter, Tracking
from slide.humans import SimulatedHuman
from slide.nominal import NominalController
from slide.policy_io import load_policy
from slide.scene import Scene


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="2 episodes of 3 steps")
    a = p.parse_args()
    episodes, steps = (2, 3) if a.quick else (8, 40)

    scene = Scene()
    solver, game = load_policy("slide")  # the shipped SLIDE checkpoint and its belief game
    tracker = GameTracker(game)
    controller = Tracking(Filtered(NominalController(scene), LearnedValueFilter(solver, tracker)), tracker)

    gen = torch.Generator().manual_seed(0)
    x, goals = scene.sample_starts(episodes, gen)  # (B, 8): robot q, q̇; human q, q̇
    human = SimulatedHuman(scene, "influenceable", goals, gen)
    controller.reset(episodes)
    active = torch.ones(episodes, dtype=torch.bool)
    ended = np.full(episodes, "running", dtype=object)
    for k in range(steps):
        u = torch.as_tensor(controller(x.numpy()))  # tracker.update(x), then the filter reads it
        report = controller.last_report
        print(f"t={k * scene.config.dt:.1f}s policy acted (fallback) in {int(report.fallback_used.sum())}/{episodes}")
        u_h = human.act(x)
        x_next = scene.step(x, u, u_h)
        human.observe(x, u, active, x_next=x_next)
        x = torch.where(active[:, None], x_next, x)
        hit = active & (scene.failure_margin(x) > 0)
        reached = active & ~hit & (scene.target_margin(x) <= 0)
        ended[hit.numpy()], ended[reached.numpy()] = "collision", f"reached by {(k + 1) * scene.config.dt:.1f}s"
        active &= ~(hit | reached)
        if not active.any():
            break
    for i, e in enumerate(ended):
        print(f"episode {i}: {e}")


if __name__ == "__main__":
    main()
