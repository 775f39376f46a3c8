"""The half-plane QP of `safefilters.qp` as a cvxpy problem: a twin to check the exact and OSQP
answers against with an independent solver, and a starting point for users who add constraints.

cvxpy is an optional dependency (`pip install 'slide-safefilters[cvxpy]'`), imported when a problem
is built: the filters themselves never need it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .qp import normalize_rows, weight_matrix

__all__ = ["SSACvxpyQP", "ssa_cvxpy_problem", "import_cvxpy", "LEVEL_MARGIN"]

LEVEL_MARGIN = 1e-10  # relative: the second stage's rows move out by v* plus this, so its set keeps an interior


def import_cvxpy():
    """The cvxpy module, or an ImportError that says how to install it."""
    try:
        import cvxpy
    except ImportError as err:
        raise ImportError(
            "the cvxpy twin of the SSA QP needs cvxpy, an optional dependency: pip install 'slide-safefilters[cvxpy]'"
        ) from err
    return cvxpy


@dataclass
class SSACvxpyQP:
    """The QP of one item in cvxpy: `problem` (the QP), variable `u`; relaxed, also `first_stage` (the
    least-worst-violation LP) and the parameter `level` its optimum moves every row out by."""

    problem: Any  # cvxpy.Problem (cvxpy objects are typed Any: cvxpy is optional)
    u: Any  # cvxpy.Variable
    objective: Any
    constraints: list = field(default_factory=list)
    first_stage: Any = None  # None unless relaxed
    level: Any = None  # None unless relaxed

    def solve(self, **kwargs) -> np.ndarray:
        """Solve (kwargs go to cvxpy's `solve`, both stages); the optimal u, NaN if the solver found none."""
        if self.first_stage is not None:
            self.first_stage.solve(**kwargs)
            v = self.first_stage.value
            if v is None or not np.isfinite(v):
                return np.full(self.u.shape, np.nan)
            self.level.value = max(float(v), 0.0) + LEVEL_MARGIN * (1.0 + abs(float(v)))
        self.problem.solve(**kwargs)
        return np.full(self.u.shape, np.nan) if self.u.value is None else np.asarray(self.u.value, dtype=float)


def ssa_cvxpy_problem(
    g: np.ndarray,
    h: np.ndarray,
    active: np.ndarray,
    nominal: np.ndarray,
    box: tuple[np.ndarray, np.ndarray],
    weights=(1.0, 1.0),
    relaxed: bool = False,
    extra_constraints: Callable | None = None,
) -> SSACvxpyQP:
    """min ||u − u_nom||²_W s.t. g_k·u <= h_k for active k, low <= u <= high (box = (low, high)); relaxed:
    lexicographic.

    The problem `HalfPlaneQP` solves: rows normalised to unit ‖g_k‖ (`normalize_rows`; the same
    half-planes, and a row's violation is the action-space distance to it), objective
    ½ (u − u_nom)ᵀ W (u − u_nom). Relaxed: first v* = min max_k (g_k·u − h_k) over the box (LP), then
    the QP with h_k + v* (+ `LEVEL_MARGIN`). Active rows with L_g = 0 that are violated make the hard
    problem infeasible and are left out of the relaxed one (no action changes them).
    `extra_constraints(u)` may return more cvxpy constraints (both stages).
    """
    cp = import_cvxpy()

    m = nominal.size
    w = weight_matrix(weights, m)
    u = cp.Variable(m, name="u")
    low, high = (np.asarray(b, dtype=float) for b in box)
    g, h, usable, blocked = normalize_rows(
        np.asarray(g, float)[None], np.asarray(h, float)[None], np.asarray(active, bool)[None], low, high
    )
    g, h = g[0], h[0]
    rows = np.flatnonzero(usable[0])
    extra = (lambda var: list(extra_constraints(var))) if extra_constraints is not None else (lambda var: [])
    obj = 0.5 * cp.quad_form(u - nominal, w)
    cons = [u >= low, u <= high] + extra(u)
    if blocked.any() and not relaxed:  # a violated row no action can change: the hard QP is infeasible
        cons.append(0 * u[0] >= 1)
    first, level = None, None
    if rows.size:
        if relaxed:
            level = cp.Parameter(nonneg=True, name="level")
            v, u1 = cp.Variable(name="v"), cp.Variable(m, name="u_first_stage")
            first = cp.Problem(cp.Minimize(v), [u1 >= low, u1 <= high, g[rows] @ u1 - h[rows] <= v] + extra(u1))
            cons.append(g[rows] @ u <= h[rows] + level)
        else:
            cons.append(g[rows] @ u <= h[rows])
    objective = cp.Minimize(obj)
    return SSACvxpyQP(cp.Problem(objective, cons), u, objective, cons, first, level)
