"""Moving circular obstacles as unactuated state: position and velocity per obstacle, constant velocity.

A filter that keeps a robot away from moving obstacles needs their motion in its derivatives (ḣ
includes −∇h·ȯ). Here the obstacles are part of the system's state, after the robot's columns:
(o_x, o_y, ȯ_x, ȯ_y) per obstacle, with drift (ȯ_x, ȯ_y, 0, 0) and no input, so a barrier is an
ordinary expression of the whole state and the measured obstacle state enters each step, exactly
as the arm SSA treats the human arm (measured velocity, zero acceleration).
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from ..interface import check_number

__all__ = ["CircularObstacles"]


class CircularObstacles:
    """K circles of fixed radii whose centres move at their (measured) velocities."""

    def __init__(self, radii: Sequence[float]):
        self.radii = np.asarray(radii, dtype=float).reshape(-1)
        for i, r in enumerate(self.radii):
            check_number(f"radii[{i}]", float(r), 0.0)
        self.count = int(self.radii.size)
        self.state_dim = 4 * self.count

    def drift(self, s: ca.SX) -> ca.SX:
        """(4K, 1) drift of the obstacle state symbol `s` (4K, 1): positions move at their velocities."""
        parts = [ca.vertcat(s[4 * i + 2], s[4 * i + 3], 0, 0) for i in range(self.count)]
        return ca.vertcat(*parts) if parts else ca.SX(0, 1)

    def centres(self, s: ca.SX) -> list[ca.SX]:
        """The K centre expressions (2, 1) of the obstacle state symbol `s`."""
        return [s[4 * i : 4 * i + 2] for i in range(self.count)]

    def centre_distances(self, point: ca.SX, s: ca.SX) -> ca.SX:
        """(K, 1): ‖point − centre_i‖ (the obstacle state symbol `s`)."""
        return ca.vertcat(*[ca.norm_2(point - c) for c in self.centres(s)])

    def distances(self, point: ca.SX, s: ca.SX, margin: float = 0.0) -> ca.SX:
        """(K, 1): ‖point − centre_i‖ − radius_i − margin (>= 0: the point is clear by the margin)."""
        check_number("margin", margin)
        return self.centre_distances(point, s) - ca.DM(self.radii + margin)

    def pack(self, positions: np.ndarray | None, velocities: np.ndarray | None) -> np.ndarray:
        """Obstacle states (B, 4K) from positions and velocities (B, K, 2) each."""
        if positions is None or velocities is None:
            raise ValueError(f"{self.count} obstacles need their positions and velocities, (B, {self.count}, 2) each")
        p, v = np.asarray(positions, dtype=float), np.asarray(velocities, dtype=float)
        if p.ndim != 3 or p.shape[1:] != (self.count, 2) or v.shape != p.shape:
            raise ValueError(
                f"obstacle positions and velocities must both have shape (B, {self.count}, 2), got {p.shape}, {v.shape}"
            )
        return np.concatenate([p, v], axis=2).reshape(p.shape[0], self.state_dim)
