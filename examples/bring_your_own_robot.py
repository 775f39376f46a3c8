"""Bring your own robot: a system in a few lines of CasADi, then SSA, CBF-QP and HOCBF filters on it.

The robot is a planar point mass (state p_x, p_y, v_x, v_y; action the acceleration in a box) that
a go-to-goal controller drives straight through a disc. Each filter wraps the controller, a short
closed loop runs for a batch of start states, and the reports say what each filter did.

    python examples/bring_your_own_robot.py
"""

import casadi as ca
import numpy as np

from safefilters.barriers import SymbolicBarrier
from safefilters.cbf import CBFConfig, CBFFilter, HOCBFConfig, HOCBFFilter
from safefilters.interface import ActuatorBoxFilter, Filtered, chain
from safefilters.safety_index import SafetyIndexConfig, SymbolicSafetyIndex, index_ssa_filter
from safefilters.systems import SymbolicSystem

# --- the system and its safety conditions, in CasADi -------------------------------------------
x = ca.SX.sym("x", 4)  # p_x, p_y, v_x, v_y
robot = SymbolicSystem(
    x, f=ca.vertcat(x[2], x[3], 0, 0), g=ca.vertcat(ca.SX.zeros(2, 2), ca.SX.eye(2)), low=[-1, -1], high=[1, 1]
)
centre, radius = ca.DM([1.0, 0.05]), 0.4
distance = ca.norm_2(x[0:2] - centre)  # to the disc's centre
ssa_index = SymbolicSafetyIndex.from_distance(robot, distance, safe_distance=radius + 0.1, k=1.0)
cbf_barrier = SymbolicBarrier(robot, -ssa_index.barrier.expression, relative_degree=1)  # h = −φ
hocbf_barrier = SymbolicBarrier(robot, distance - radius - 0.05)  # relative degree 2, detected


def go_to_goal(state: np.ndarray) -> np.ndarray:
    """PD towards (2, 0), deliberately too strong (it leaves the box: the filters must clip)."""
    return 2.0 * (np.array([2.0, 0.0]) - state[:, 0:2]) - 2.0 * state[:, 2:4]


def closed_loop(controller, x0: np.ndarray, dt: float = 0.02, steps: int = 250) -> tuple[np.ndarray, list]:
    """Euler steps of the batch; the closest approach to the disc's surface per item, and the reports."""
    state, closest, reports = x0.copy(), np.full(len(x0), np.inf), []
    for _ in range(steps):
        u = controller(state)
        reports.append(getattr(controller, "last_report", None))
        state = state + dt * (robot.f(state) + np.einsum("bnm,bm->bn", robot.g(state), u))
        closest = np.minimum(closest, np.linalg.norm(state[:, 0:2] - np.array([1.0, 0.05]), axis=1) - radius)
    return closest, reports


if __name__ == "__main__":
    starts = np.column_stack([np.zeros(4), np.linspace(-0.2, 0.2, 4), np.zeros((4, 2))])
    box = ActuatorBoxFilter(robot.action_low, robot.action_high)
    filters = {
        "none (box only)": box,
        "SSA": index_ssa_filter(ssa_index, robot.action_low, robot.action_high, SafetyIndexConfig(eta=0.1)),
        "CBF-QP then box": chain(CBFFilter(cbf_barrier, [-1e3, -1e3], [1e3, 1e3], CBFConfig(alpha=2.0)), box),
        "HOCBF": HOCBFFilter(hocbf_barrier, robot.action_low, robot.action_high, HOCBFConfig(alpha1=1.5, alpha2=1.5)),
    }
    for name, safety_filter in filters.items():
        closest, reports = closed_loop(Filtered(go_to_goal, safety_filter), starts)
        statuses = np.concatenate([r.solver_status for r in reports])
        counts = {s: int((statuses == s).sum()) for s in np.unique(statuses)}
        print(f"{name:16s} closest clearance {closest.min():+.3f} m; statuses over the run {counts}")
        first = reports[0]
        print(
            f"{'':16s} first step: intervened {first.intervened.tolist()}, safety value {first.safety_value.round(3)}"
        )
        assert np.all(np.isfinite(closest))
