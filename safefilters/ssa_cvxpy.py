"""The half-plane QP of `safefilters.qp` as a cvxpy problem: a twin to check the OSQP answers against,
and a starting point for users who want to add their own constraints."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .qp import normalize_rows, weight_matrix

@dataclass
class SSACvxpyQP:
    """The SSA QP of one item as a cvxpy problem: `problem`, variable `u` (and `slack` if relaxed)."""

    problem: object
    u: object
    slack: object | None
    objective: object
    constraints: list = field(default_factory=list)

    def solve(self, **kwargs) -> np.ndarray:
        """Solve (kwargs go to cvxpy's `solve`); the optimal u, NaN if the solver found none."""
        self.problem.solve(**kwargs)
        return np.full(self.u.shape, np.nan) if self.u.value is None else np.asarray(self.u.value, dtype=float)


def ssa_cvxpy_problem(g: np.ndarray, h: np.ndarray, active: np.ndarray, nominal: np.ndarray, low: np.ndarray,
                      high: np.ndarray, weights=(1.0, 1.0), relaxed: bool = False, slack_weight: float = 100.0,
                      extra_constraints: Callable | None = None) -> SSACvxpyQP:
    """min ||u − u_nom||²_W (+ ρ||σ||²) s.t. g_k·u <= h_k (+ σ_k) for active k, low <= u <= high.

    Exactly the problem `SSAQP` gives OSQP: rows normalised to unit ‖g_k‖ (`normalize_rows`; the
    same half-planes, so the hard QP is unchanged, and the relaxed QP's slack σ_k is the torque-space
    distance to half-plane k), objective ½ (u − u_nom)ᵀ W (u − u_nom) + ½ ρ ||σ||² (the same
    minimiser as the unhalved one). `extra_constraints(u)` may return more cvxpy constraints.
    """
    import cvxpy as cp

    m = nominal.size
    w = weight_matrix(weights, m)
    u = cp.Variable(m, name="u")
    low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    g, h, usable, _ = normalize_rows(np.asarray(g, float)[None], np.asarray(h, float)[None],
                                     np.asarray(active, bool)[None], low, high)
    g, h = g[0], h[0]
    rows = np.flatnonzero(usable[0])
    obj = 0.5 * cp.quad_form(u - nominal, w)
    cons = [u >= low, u <= high]
    slack = None
    if rows.size:
        if relaxed:
            slack = cp.Variable(rows.size, nonneg=True, name="slack")
            cons.append(g[rows] @ u - slack <= h[rows])
            obj = obj + 0.5 * slack_weight * cp.sum_squares(slack)
        else:
            cons.append(g[rows] @ u <= h[rows])
    if extra_constraints is not None:
        cons += list(extra_constraints(u))
    objective = cp.Minimize(obj)
    return SSACvxpyQP(cp.Problem(objective, cons), u, slack, objective, cons)
