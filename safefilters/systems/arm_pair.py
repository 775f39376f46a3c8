"""The two-arm scene as a control-affine system, and its capsule-pair index and barriers.

State (q1, q2, q̇1, q̇2) of the actuated robot arm in `robot_columns`, then the obstacle (human) arm's
measured joint state in `obstacle_columns` (default 0-3 and 4-7, the scene's layout). The obstacle
moves at its measured joint velocity with zero joint acceleration (its torques are unknown), exactly
as the SSA's index treats it (`safefilters.ssa_index`); the action is the robot's torque.

Per capsule pair (robot link i, obstacle link j; row 2 i + j), from `CapsulePairIndex`'s terms:

- `ArmPairIndex`: the SSA index φ = D² − d² − k ḋ and its Lie derivatives, rows of the SSA filter;
- `ArmIndexBarrier`: h = −φ (relative degree 1), for the CBF-QP;
- `ArmDistanceBarrier`: h = d − D (centre-line distance minus D = d_min + both radii; relative
  degree 2), for the HOCBF, with ḣ = ḋ and ḧ = d̈ = L_f² h + L_g L_f h · u recovered from the index's
  public terms: φ̇ = −2 d ḋ − k d̈ with L_g φ = −k L_g d̈, so L_g L_f h = −L_g φ / k and
  L_f² h = −(L_f φ + 2 d ḋ) / k, exact algebra on an index built with k = `DISTANCE_INDEX_K` (its
  only cost is rounding: about 1e-16 of 2 d ḋ / k). The index keeps d >= its `min_distance`
  (1e-6 m) inside 1/d; the same clamp is used here, so d̈ is the index's wherever the centre lines
  are not touching.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from ..arm import CASADI_OPS, ArmParams, forward_dynamics
from ..barriers import BarrierTerms
from ..interface import check_number
from ..ssa_index import N_PAIRS, CapsulePairIndex
from .base import SymbolicSystem

__all__ = ["DISTANCE_INDEX_K", "ArmDistanceBarrier", "ArmIndexBarrier", "ArmPairIndex", "ArmPairSystem"]

DISTANCE_INDEX_K = 1.0  # m·s: the k of the index d̈ is recovered from (any k > 0 gives the same d̈)


class ArmPairSystem(SymbolicSystem):
    """The robot arm (actuated, its torque box) and the obstacle arm (coasting at its measured
    joint velocity) as one 8-state control-affine system, state (robot q, q̇, obstacle q, q̇)."""

    def __init__(self, robot: ArmParams, obstacle: ArmParams):
        x, u = ca.SX.sym("x", 8), ca.SX.sym("u", 2)
        qdd = ca.vertcat(*forward_dynamics(robot, x[1], x[2], x[3], u[0], u[1], CASADI_OPS))
        drift = ca.substitute(qdd, u, ca.DM.zeros(2))
        f = ca.vertcat(x[2], x[3], drift, x[6], x[7], 0, 0)
        g = ca.vertcat(ca.SX.zeros(2, 2), ca.jacobian(qdd, u), ca.SX.zeros(4, 2))  # q̈ is affine in u
        super().__init__(x, f, g, robot.torque_low, robot.torque_high, name="arm_pair")
        self.robot, self.obstacle = robot, obstacle


def _columns(robot_columns: Sequence[int], obstacle_columns: Sequence[int]) -> tuple[list[int], list[int]]:
    rc, oc = [int(c) for c in robot_columns], [int(c) for c in obstacle_columns]
    if len(rc) != 4 or len(oc) != 4:
        raise ValueError("robot_columns and obstacle_columns must each name 4 state columns (q1, q2, q̇1, q̇2)")
    if min(rc + oc) < 0:
        raise ValueError("state columns must be non-negative")
    return rc, oc


class ArmPairIndex:
    """`CapsulePairIndex` on a full state batch: `evaluate(state (B, n))` -> its `IndexTerms` (4 rows)."""

    def __init__(
        self,
        robot: ArmParams,
        obstacle: ArmParams,
        d_min: float,
        k: float,
        witness_motion: bool = True,
        robot_columns: Sequence[int] = (0, 1, 2, 3),
        obstacle_columns: Sequence[int] = (4, 5, 6, 7),
        backend: str = "numpy",
    ):
        self.robot_columns, self.obstacle_columns = _columns(robot_columns, obstacle_columns)
        self.index = CapsulePairIndex(robot, obstacle, d_min, k, witness_motion, backend=backend)
        self.rows, self.action_dim = N_PAIRS, 2
        self.width = max(self.robot_columns + self.obstacle_columns) + 1

    def evaluate(self, state: np.ndarray):
        x = np.asarray(state, dtype=float)
        if x.ndim != 2 or x.shape[1] < self.width:
            raise ValueError(f"state must have at least {self.width} columns, got shape {x.shape}")
        return self.index.evaluate(x[:, self.robot_columns], x[:, self.obstacle_columns])


class ArmIndexBarrier:
    """h = −φ per capsule pair (h >= 0: outside the SSA index's unsafe set), relative degree 1."""

    relative_degree = 1

    def __init__(
        self, robot: ArmParams, obstacle: ArmParams, d_min: float, k: float, backend: str = "numpy", **columns
    ):
        check_number("d_min", d_min, 0.0)
        check_number("k", k, 0.0)
        self.pairs = ArmPairIndex(robot, obstacle, d_min, k, backend=backend, **columns)
        self.rows, self.action_dim = self.pairs.rows, 2

    def evaluate(self, state: np.ndarray) -> BarrierTerms:
        t = self.pairs.evaluate(state)
        return BarrierTerms(-t.phi, -t.lf, lg=-t.lg)


class ArmDistanceBarrier:
    """h = d − (d_min + r_robot + r_obstacle) per capsule pair (h >= 0: capsules at least d_min
    apart), relative degree 2; ḣ and ḧ from the index terms (module docstring)."""

    relative_degree = 2

    def __init__(self, robot: ArmParams, obstacle: ArmParams, d_min: float, backend: str = "numpy", **columns):
        check_number("d_min", d_min, 0.0)
        self.pairs = ArmPairIndex(robot, obstacle, d_min, DISTANCE_INDEX_K, backend=backend, **columns)
        self.safe_distance = self.pairs.index.safe_distance
        self.rows, self.action_dim = self.pairs.rows, 2

    def evaluate(self, state: np.ndarray) -> BarrierTerms:
        t = self.pairs.evaluate(state)
        k, d = DISTANCE_INDEX_K, np.maximum(t.distance, self.pairs.index.min_distance)
        lf2 = -(t.lf + 2 * d * t.distance_dot) / k
        return BarrierTerms(t.distance - self.safe_distance, t.distance_dot, lf2=lf2, lglf=-t.lg / k)
