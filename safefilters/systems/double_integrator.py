"""A planar double integrator among moving circular obstacles.

State (p_x, p_y, v_x, v_y) of the point mass, then (o_x, o_y, ȯ_x, ȯ_y) per obstacle
(`CircularObstacles`: constant measured velocity, unactuated); action the acceleration (a_x, a_y)
in a box. A distance to an obstacle has relative degree 2 (the action reaches it through v).
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from ..barriers import SymbolicBarrier
from ..interface import check_number
from ..safety_index import SymbolicSafetyIndex
from .base import SymbolicSystem
from .obstacles import CircularObstacles

__all__ = ["DoubleIntegrator"]


class DoubleIntegrator(SymbolicSystem):
    """`ṗ = v, v̇ = u`, |u_i| <= accel_limit_i, with K moving circular obstacles in the state.

    `distance_barrier` gives the HOCBF's rows h_i = ‖p − o_i‖ − r_i − margin (relative degree 2),
    `safety_index` the SSA's φ_i = (r_i + margin)² − ‖p − o_i‖² − k d/dt ‖p − o_i‖.
    """

    def __init__(self, radii: Sequence[float] = (), accel_limit: Sequence[float] = (1.0, 1.0)):
        self.obstacles = CircularObstacles(radii)
        limit = np.asarray(accel_limit, dtype=float)
        if limit.shape != (2,):
            raise ValueError(f"accel_limit must be two numbers, got {accel_limit!r}")
        for i, a in enumerate(limit):
            check_number(f"accel_limit[{i}]", float(a), 0.0, strict_low=True)
        k4 = self.obstacles.state_dim
        x = ca.SX.sym("x", 4 + k4)
        f = ca.vertcat(x[2], x[3], 0, 0, self.obstacles.drift(x[4:]))
        g = ca.vertcat(ca.SX.zeros(2, 2), ca.SX.eye(2), ca.SX.zeros(k4, 2))
        super().__init__(x, f, g, -limit, limit, name="double_integrator")
        self.position, self.obstacle_state = x[0:2], x[4:]

    def state(self, robot: np.ndarray, positions: np.ndarray | None = None, velocities: np.ndarray | None = None):
        """The full state (B, 4 + 4K) from the point mass's (B, 4) and the obstacles' (B, K, 2) each."""
        r = np.asarray(robot, dtype=float)
        if r.ndim != 2 or r.shape[1] != 4:
            raise ValueError(f"robot state must have shape (B, 4), got {r.shape}")
        if self.obstacles.count == 0:
            return r
        return np.concatenate([r, self.obstacles.pack(positions, velocities)], axis=1)

    def distance_barrier(self, margin: float = 0.0) -> SymbolicBarrier:
        """One row per obstacle, h_i = ‖p − o_i‖ − r_i − margin (relative degree 2)."""
        h = self.obstacles.distances(self.position, self.obstacle_state, margin)
        return SymbolicBarrier(self, h, relative_degree=2, name="double_integrator_distance")

    def safety_index(self, margin: float = 0.0, k: float = 1.0) -> SymbolicSafetyIndex:
        """The SSA index of each obstacle on the centre distance, D_i = r_i + margin."""
        d = self.obstacles.centre_distances(self.position, self.obstacle_state)
        check_number("margin", margin)
        return SymbolicSafetyIndex.from_distance(
            self, d, self.obstacles.radii + margin, k, name="double_integrator_index"
        )
