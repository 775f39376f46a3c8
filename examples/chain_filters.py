"""Chain safety filters: the SSA, then a value filter, then the actuator box, each with its own report.

In a chain each filter's output is the next one's nominal action; the merged report says whether any
stage intervened, and `report.stages` keeps every stage's own report. Here a user's controller goes
through the tuned SSA, a (toy) value filter that calls an action unsafe when its total effort |u|₁
exceeds 30 N·m (its fallback: zero torque), and finally the robot's actuator box.

    python examples/chain_filters.py            # 200 random states
    python examples/chain_filters.py --quick    # 8
"""

import argparse

import numpy as np
import torch

from safefilters.interface import ActuatorBoxFilter, Filtered, chain
from safefilters.ssa import SSAConfig, SSAFilter
from safefilters.value_filter import ValueThresholdFilter
from slide.scene import Scene


def my_controller(state: np.ndarray) -> np.ndarray:
    """A joint PD to a pose reaching into the human's side, blind to the human and its torque limits."""
    q, qd = state[:, :2], state[:, 2:4]
    return 25.0 * (np.array([1.2, 0.2]) - q) - 3.0 * qd


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="8 states")
    a = p.parse_args()
    n = 8 if a.quick else 200

    scene = Scene()
    c = scene.config
    low, high = c.robot.torque_low, c.robot.torque_high
    ssa = SSAFilter(c.robot, c.human, SSAConfig(), (0, 1, 2, 3), (4, 5, 6, 7))
    effort = ValueThresholdFilter(
        value=lambda s, u: np.abs(u).sum(axis=1) - 30.0,  # > 0: "unsafe"
        fallback=lambda s: np.zeros((len(s), 2)),
        low=low,
        high=high,
    )
    safe = Filtered(my_controller, chain(ssa, effort, ActuatorBoxFilter(low, high)))

    states = scene.sample_initial_states(n, torch.Generator().manual_seed(0)).numpy()
    action = safe(states)
    report = safe.last_report
    for name, stage in zip(("ssa", "effort", "box"), report.stages):
        names, counts = np.unique(stage.solver_status.astype(str), return_counts=True)
        statuses = ", ".join(f"{name} {count}" for name, count in zip(names, counts))
        print(
            f"{name:7s} intervened {int(stage.intervened.sum())}/{n}, fallback {int(stage.fallback_used.sum())}, "
            f"statuses: {statuses}"
        )
    print(f"any stage intervened on {int(report.intervened.sum())}/{n} states")
    assert np.all(np.isfinite(action)) and np.all((action >= low) & (action <= high))
    assert np.all(np.abs(action).sum(axis=1) <= 30.0 + 1e-9)  # the effort filter's promise holds at the end


if __name__ == "__main__":
    main()
