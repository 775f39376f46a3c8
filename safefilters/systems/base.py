"""The control-affine system protocol every model-based filter is written against.

A system is `ẋ = f(x) + g(x) u` with `u` in a box. A filter needs, batch-first in numpy:

- `state_dim`, `action_dim`, `action_low`, `action_high` (the actuator box, finite);
- `f(x)`: (B, n) -> (B, n) and `g(x)`: (B, n) -> (B, n, m);
- optionally `symbolic()`: the same dynamics as CasADi expressions of one state (`SymbolicDynamics`),
  from which barrier derivatives and discrete-time models are derived exactly (never by finite
  differences).

`SymbolicSystem` builds all of it from a few lines of CasADi: the user writes `f` and `g` of a
symbolic state once, and the batched numpy evaluation comes from one mapped CasADi call.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np

from ..casadi_map import MappedFunction

__all__ = ["ControlAffineSystem", "SymbolicDynamics", "SymbolicSystem", "check_box"]


@dataclass(frozen=True)
class SymbolicDynamics:
    """`ẋ = f(x) + g(x) u` as CasADi expressions of the symbol `x` (n, 1): `f` (n, 1), `g` (n, m)."""

    x: ca.SX
    f: ca.SX
    g: ca.SX

    def __post_init__(self):
        n = self.x.shape[0]
        if self.x.shape != (n, 1) or not self.x.is_symbolic():
            raise ValueError(f"x must be a symbolic column vector, got shape {self.x.shape}")
        if self.f.shape != (n, 1):
            raise ValueError(f"f must have shape ({n}, 1) like x, got {self.f.shape}")
        if self.g.shape[0] != n:
            raise ValueError(f"g must have {n} rows like x, got shape {self.g.shape}")

    @property
    def action_dim(self) -> int:
        return int(self.g.shape[1])

    def xdot(self, u: ca.SX) -> ca.SX:
        """The closed-form vector field at action `u` (m, 1)."""
        return self.f + ca.mtimes(self.g, u)


@runtime_checkable
class ControlAffineSystem(Protocol):
    """`ẋ = f(x) + g(x) u`, u in [action_low, action_high]; batched numpy in and out."""

    state_dim: int
    action_dim: int
    action_low: np.ndarray  # (m,)
    action_high: np.ndarray  # (m,)

    def f(self, x: np.ndarray) -> np.ndarray:
        """(B, n) -> (B, n): the drift."""
        ...

    def g(self, x: np.ndarray) -> np.ndarray:
        """(B, n) -> (B, n, m): the input matrix."""
        ...

    def symbolic(self) -> SymbolicDynamics | None:
        """The same dynamics in CasADi, or None where the system has no symbolic form."""
        ...


def check_box(low, high, m: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """An actuator box as two finite (m,) float arrays with low <= high, or a ValueError saying why."""
    lo, hi = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    if lo.ndim != 1 or lo.shape != hi.shape or (m is not None and lo.shape != (m,)):
        want = f"({m},)" if m is not None else "(m,)"
        raise ValueError(f"the action box must be two {want} vectors, got shapes {lo.shape} and {hi.shape}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(f"the action box must be finite, got low {lo.tolist()} and high {hi.tolist()}")
    if np.any(lo > hi):
        raise ValueError(f"the action box needs low <= high, got low {lo.tolist()} and high {hi.tolist()}")
    return lo, hi


class SymbolicSystem:
    """A control-affine system from CasADi expressions; `f` and `g` are evaluated for whole batches.

    Example (a planar double integrator, state (p_x, p_y, v_x, v_y), action the acceleration):

        x = ca.SX.sym("x", 4)
        system = SymbolicSystem(x, f=ca.vertcat(x[2], x[3], 0, 0), g=ca.vertcat(ca.SX.zeros(2, 2), ca.SX.eye(2)),
                                low=[-1, -1], high=[1, 1])
    """

    def __init__(self, x: ca.SX, f: ca.SX | ca.DM, g: ca.SX | ca.DM, low, high, name: str = "system"):
        self.dynamics = SymbolicDynamics(x, ca.SX(f), ca.SX(g))
        self.name = name
        self.state_dim, self.action_dim = int(x.shape[0]), self.dynamics.action_dim
        self.action_low, self.action_high = check_box(low, high, self.action_dim)
        # dense outputs: the mapped call writes only an output's structural nonzeros (e.g. of ca.SX.eye)
        self._f = MappedFunction(ca.Function(f"{name}_f", [x], [ca.densify(self.dynamics.f)]))
        self._g = MappedFunction(ca.Function(f"{name}_g", [x], [ca.densify(self.dynamics.g)]))

    def _states(self, x: np.ndarray) -> np.ndarray:
        a = np.asarray(x, dtype=float)
        if a.ndim != 2 or a.shape[1] != self.state_dim:
            raise ValueError(f"{self.name}: states must have shape (B, {self.state_dim}), got {a.shape}")
        return a

    def f(self, x: np.ndarray) -> np.ndarray:
        return self._f(self._states(x))[:, :, 0]

    def g(self, x: np.ndarray) -> np.ndarray:
        return self._g(self._states(x))

    def symbolic(self) -> SymbolicDynamics:
        return self.dynamics
