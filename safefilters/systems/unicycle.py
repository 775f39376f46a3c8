"""A kinematic unicycle among moving circular obstacles, kept safe through a look-ahead point.

State (x, y, θ), then (o_x, o_y, ȯ_x, ȯ_y) per obstacle (`CircularObstacles`); action (v, ω) in a
box. The distance of the unicycle's centre has relative degree 1 in v only where the obstacle is
not abeam (ḋ = v n·(cos θ, sin θ), and ω never enters): a CBF on it loses its action wherever
n ⟂ heading. The barriers here use the look-ahead point p = (x, y) + ℓ (cos θ, sin θ), ℓ > 0,
whose velocity ṗ = [[cos θ, −ℓ sin θ], [sin θ, ℓ cos θ]] (v, ω) is invertible: its distance has
relative degree 1 everywhere away from the obstacle's centre. The centre then stays at least
`margin − ℓ` clear whenever the look-ahead point is `margin` clear, so take margin >= ℓ + the
robot's radius.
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

__all__ = ["Unicycle"]


class Unicycle(SymbolicSystem):
    """`ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω`, (v, ω) in [low, high], with K moving obstacles in the state."""

    def __init__(
        self,
        radii: Sequence[float] = (),
        lookahead: float = 0.2,
        low: Sequence[float] = (-1.0, -2.0),
        high: Sequence[float] = (1.0, 2.0),
    ):
        check_number("lookahead", lookahead, 0.0, strict_low=True)
        self.obstacles, self.lookahead = CircularObstacles(radii), float(lookahead)
        k4 = self.obstacles.state_dim
        x = ca.SX.sym("x", 3 + k4)
        th = x[2]
        f = ca.vertcat(0, 0, 0, self.obstacles.drift(x[3:]))
        g = ca.vertcat(ca.horzcat(ca.cos(th), 0), ca.horzcat(ca.sin(th), 0), ca.horzcat(0, 1), ca.SX.zeros(k4, 2))
        super().__init__(x, f, g, low, high, name="unicycle")
        self.point = x[0:2] + self.lookahead * ca.vertcat(ca.cos(th), ca.sin(th))
        self.obstacle_state = x[3:]

    def state(self, robot: np.ndarray, positions: np.ndarray | None = None, velocities: np.ndarray | None = None):
        """The full state (B, 3 + 4K) from the unicycle's (B, 3) and the obstacles' (B, K, 2) each."""
        r = np.asarray(robot, dtype=float)
        if r.ndim != 2 or r.shape[1] != 3:
            raise ValueError(f"robot state must have shape (B, 3), got {r.shape}")
        if self.obstacles.count == 0:
            return r
        return np.concatenate([r, self.obstacles.pack(positions, velocities)], axis=1)

    def distance_barrier(self, margin: float = 0.0) -> SymbolicBarrier:
        """One row per obstacle, h_i = ‖p − o_i‖ − r_i − margin of the look-ahead point (degree 1)."""
        h = self.obstacles.distances(self.point, self.obstacle_state, margin)
        return SymbolicBarrier(self, h, relative_degree=1, name="unicycle_distance")

    def safety_index(self, margin: float = 0.0) -> SymbolicSafetyIndex:
        """The SSA index of the look-ahead point, φ_i = (r_i + margin)² − ‖p − o_i‖² (k = 0: its
        distance has relative degree 1, so ḋ depends on the action and cannot enter φ)."""
        check_number("margin", margin)
        d = self.obstacles.centre_distances(self.point, self.obstacle_state)
        return SymbolicSafetyIndex.from_distance(self, d, self.obstacles.radii + margin, 0.0, name="unicycle_index")
