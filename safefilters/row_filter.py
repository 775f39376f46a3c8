"""One QP safety filter for every safety condition that is a set of half-planes in the action.

A row source maps a state batch to `ConstraintRows`: per item and row `g·u <= h` where `active`,
plus the filter's safety value, the emergency priority of each row and extras to report. The SSA
(`safefilters.ssa`, `safefilters.safety_index`), the CBF-QP and the HOCBF (`safefilters.cbf`) are
row sources; `RowQPFilter` hands their rows to `safefilters.qp.HalfPlaneQP`, which decides per item
between passthrough, the QP, its relaxation and the emergency action, and reports which.

The QP layer's exact solver is planar (m = 2, the default there); other m use its OSQP back end with
an LP-based feasibility check and relaxation (`solver="auto"` picks).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from .interface import FilterReport, check_batch
from .qp import HalfPlaneQP, QPSettings

__all__ = ["ConstraintRows", "QPFilterConfig", "RowQPFilter", "RowSource", "make_qp"]


@dataclass
class ConstraintRows:
    """Half-plane rows of a batch: `g` (B, P, m), `h` (B, P), `active` (B, P) bool (g·u <= h where
    active), `safety_value` (B,) for the report, `priority` (B, P) (the emergency action serves the
    largest; None: the row most violated by the nominal action) and `extras` for the report."""

    g: np.ndarray
    h: np.ndarray
    active: np.ndarray
    safety_value: np.ndarray
    priority: np.ndarray | None = None
    extras: dict = field(default_factory=dict)


@runtime_checkable
class RowSource(Protocol):
    """A safety condition as QP rows: `rows` per item, `constraint_rows(state (B, n))`."""

    rows: int

    def constraint_rows(self, state: np.ndarray) -> ConstraintRows: ...


@dataclass(frozen=True)
class QPFilterConfig:
    """The QP fields shared by the row-based filters (tolerances at `QPSettings`' defaults)."""

    weights: tuple | None = None  # W: None = identity; the diagonal (one weight per action) or a full SPD matrix
    solver: str = "auto"  # "auto": "exact" for m = 2, else "osqp"; "exact": active-set enumeration (m = 2 only)
    layout: str = "per_item"  # OSQP only: "per_item" or "block"

    def __post_init__(self):
        if self.solver not in ("auto", "exact", "osqp"):
            raise ValueError(f"solver must be 'auto', 'exact' or 'osqp', got {self.solver!r}")
        if self.weights is not None and np.ndim(self.weights) not in (1, 2):
            raise ValueError(f"weights must be a diagonal or a matrix, got {self.weights!r}")
        self.qp_settings(2 if self.weights is None else len(self.weights))  # validates weights (own size), layout

    def qp_settings(self, m: int = 2) -> QPSettings:
        """The `QPSettings` for m actions."""
        weights = (1.0,) * m if self.weights is None else self.weights
        solver = ("exact" if m == 2 else "osqp") if self.solver == "auto" else self.solver
        return QPSettings(weights=weights, solver=solver, layout=self.layout)


def make_qp(low, high, config: QPFilterConfig, rows: int) -> HalfPlaneQP:
    """`HalfPlaneQP` for this box (its size m) with the config's settings; a clear ValueError where
    they do not fit m (weights of another size, the exact solver with m != 2)."""
    return HalfPlaneQP(low, high, config.qp_settings(np.asarray(low, dtype=float).size), rows)


class RowQPFilter:
    """`SafetyFilter`: `min ||u − u_nom||²_W s.t. the source's active rows, box`, per batch item.

    Report: `safety_value` and the extras are the source's; `solver_status` and `fallback_used` are
    `HalfPlaneQP`'s, and its info (`violation`, `residual` (B, P) = g·u − h of every active row,
    NaN where inactive, `box_violation`, `osqp_iter`) lands in the extras. `intervened` is set
    wherever the action differs from the nominal one or a fallback produced it.
    """

    def __init__(self, source: RowSource, qp: HalfPlaneQP):
        if qp.rows != source.rows:
            raise ValueError(f"the QP takes {qp.rows} rows, the source gives {source.rows}")
        self.source, self.qp = source, qp
        self.low, self.high = qp.low, qp.high
        self.timings: list[float] = []  # seconds per filter call

    def reset(self, batch: int) -> None:
        """Forget warm starts (a new batch of episodes)."""
        self.qp.reset()

    def filter(self, state: np.ndarray, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        t_start = time.perf_counter()
        x = check_batch("state", state)
        u_nom = check_batch("nominal", nominal, self.low.size)
        if u_nom.shape[0] != x.shape[0]:
            raise ValueError(f"state and nominal batch sizes differ: {x.shape[0]} vs {u_nom.shape[0]}")
        rows = self.source.constraint_rows(x)
        action, info = self.qp.solve(rows.g, rows.h, rows.active, u_nom, priority=rows.priority)
        report = FilterReport(
            intervened=np.any(action != u_nom, axis=1) | info["fallback"],
            safety_value=rows.safety_value,
            solver_status=info.pop("status"),
            fallback_used=info.pop("fallback"),
            extras={**rows.extras, **info},
        )
        self.timings.append(time.perf_counter() - t_start)
        return action, report
