"""The Safe Set Algorithm (SSA; Liu & Tomizuka 2014) as a reusable QP safety filter.

Kept apart (SPARK-style: the safety index is a monitor, the filter only uses it):

- `safefilters.ssa_index.CapsulePairIndex`: the safety index φ = D² − d² − k ḋ of every capsule
  pair between a controlled two-link arm and a measured obstacle arm, and its Lie derivatives
  `φ̇ = L_f φ + L_g φ · u` (the derivation is in that module);
- `safefilters.qp.HalfPlaneQP`: per batch item the QP

      min ||u − u_nom||²_W   s.t.   L_g φ_i · u ≤ −η − L_f φ_i  for every pair with φ_i ≥ 0,
                                    u_min ≤ u ≤ u_max,

  solved exactly by enumerating its active sets, batched (`safefilters.qp_exact`; OSQP, with
  problems set up once and warm-started, is the alternative back end, `solver="osqp"`);
- `SSAFilter` (here): the index's rows handed to the QP, behind the `SafetyFilter` interface;
- `ssa_cvxpy_problem` (`safefilters.ssa_cvxpy`): the same QP in cvxpy for users who want to add
  their own constraints.

Infeasible QPs (checked exactly per item by enumerating the vertices of the 2-D feasible polygon)
are relaxed lexicographically: the least worst violation over the torque box first (every row
scaled to unit ‖L_g φ_i‖, so a row's violation is the torque-space distance to its half-plane),
then the nearest action to the nominal one among those that achieve it; reported as
`STATUS_RELAXED` with `fallback_used` and the violation (in φ̇ units) in `extras["violation"]`.
Where the index overflows (non-finite terms of an active pair) or OSQP fails (OSQP back end), the
emergency action is the box corner that minimises φ̇ of that item's most critical pair (bang-bang,
u_j = u_min,j if (L_g φ)_j > 0 else u_max,j), reported as `STATUS_FAILED`. The nominal action is
never returned silently for an item that needs the QP.

This module (and those it uses) imports neither `slide` nor `comparisons`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .arm import ArmParams
from .interface import check_batch, check_number
from .qp import (
    HalfPlaneQP,
    QPSettings,
    box_rows,
    feasible_2d,
    normalize_rows,  # noqa: F401 (re-exported)
    weight_matrix,
)
from .qp_osqp import OSQP_SOLVED, OSQP_SOLVED_INACCURATE  # noqa: F401 (re-exported)
from .row_filter import RowQPFilter
from .safety_index import SSARows
from .ssa_cvxpy import SSACvxpyQP, ssa_cvxpy_problem
from .ssa_index import N_PAIRS, CapsulePairIndex, IndexTerms, check_backend  # noqa: F401 (re-exported)
from .systems.arm_pair import ArmPairIndex

__all__ = [
    "SSAConfig",
    "SSAFilter",
    "SSAQP",
    "CapsulePairIndex",
    "IndexTerms",
    "N_PAIRS",
    "SSACvxpyQP",
    "ssa_cvxpy_problem",
    "feasible_2d",
    "normalize_rows",
    "box_rows",
    "weight_matrix",
    "QPSettings",
    "HalfPlaneQP",
]


@dataclass(frozen=True)
class SSAConfig:
    """Safety-index and QP parameters. The index defaults (d_min, k, eta) were tuned on the tabletop
    scene on seeds 1 and 2, never on the tables' seed 0; the search and its results are in the
    project's research log (docs/research-log.md)."""

    d_min: float = 0.05  # m: capsule-surface clearance the index keeps (φ ≥ 0 inside it, at rest)
    k: float = 0.05  # m·s: weight of the approach speed −ḋ in φ (larger reacts earlier)
    eta: float = 0.1  # m²/s: required decrease rate of φ where φ ≥ 0
    weights: tuple = (1.0, 1.0)  # W: the diagonal (one weight per joint) or a full symmetric PD matrix
    solver: str = "exact"  # "exact": batched active-set enumeration; "osqp": OSQP, in the `layout` below
    eps_abs: float = 1e-8  # OSQP absolute tolerance (solutions are then polished)
    eps_rel: float = 1e-8  # OSQP relative tolerance
    max_iter: int = 20000  # OSQP iteration cap
    polish: bool = True  # OSQP solution polishing (exact active-set solve after ADMM)
    feasibility_tol: float = 1e-9  # relative tolerance of the exact per-item feasibility check
    constraint_tol: float = 1e-6  # an OSQP answer must meet its rows to this, else the emergency action
    layout: str = "per_item"  # OSQP only: "per_item": one problem per item; "block": one block-diagonal problem
    witness_motion: bool = True  # keep the ṡ, ṫ terms of d̈ (exact); False: witness points held fixed
    index_backend: str = "numpy"  # the index's arithmetic: "numpy" (no torch) or "torch" (the scene's tables)

    def __post_init__(self):
        for name in ("d_min", "k", "eta"):
            check_number(name, getattr(self, name), 0.0)
        if not isinstance(self.witness_motion, (bool, np.bool_)):
            raise ValueError(f"witness_motion must be True or False, got {self.witness_motion!r}")
        check_backend(self.index_backend, "index_backend")
        self.qp_settings()  # validates the QP fields (weights, solver, tolerances, layout)
        weight_matrix(self.weights, 2)  # the arm has two joints

    def qp_settings(self) -> QPSettings:
        """The QP part of this config."""
        return QPSettings(
            weights=self.weights,
            solver=self.solver,
            eps_abs=self.eps_abs,
            eps_rel=self.eps_rel,
            max_iter=self.max_iter,
            polish=self.polish,
            feasibility_tol=self.feasibility_tol,
            constraint_tol=self.constraint_tol,
            layout=self.layout,
        )


class SSAQP(HalfPlaneQP):
    """`HalfPlaneQP` with the settings of an `SSAConfig` and one row per capsule pair."""

    def __init__(self, low: np.ndarray, high: np.ndarray, config: SSAConfig = SSAConfig()):
        super().__init__(low, high, config.qp_settings(), N_PAIRS)
        self.config = config


# --- the filter ----------------------------------------------------------------------------------


class SSAFilter(RowQPFilter):
    """SSA QP filter for a controlled arm among the capsules of an obstacle arm (`SafetyFilter`).

    The arm instance of the generic row filter: `SSARows` (`safefilters.safety_index`) over the
    capsule-pair index (`safefilters.systems.ArmPairIndex`), solved by `SSAQP`.

    state (B, n) holds the robot's joint state (q1, q2, q̇1, q̇2) in `robot_columns` and the measured
    obstacle joint state in `obstacle_columns`; nominal (B, 2) are robot torques. Returns the
    filtered torques (always finite and inside the robot's torque box) and a `FilterReport`:

    - `safety_value`: max_i φ_i (φ ≥ 0: inside the index's unsafe set);
    - `solver_status`: passthrough (every φ < 0, or the nominal action already meets every active
      constraint: returned unchanged), clipped (the same, but the nominal action was outside the
      box: clipped into it), solved, relaxed (infeasible: least worst violation, then nearest), failed (emergency:
      the box corner that decreases φ fastest for the pair of largest φ);
    - `extras`: `phi` (B, 4), `active` (B, 4), `violation` (B,) = max over active pairs of
      (L_gφ_i u − (−η − L_fφ_i))⁺, `residual` (B, 4) of every active constraint (NaN where
      inactive), `box_violation` (B,) of the solver's answer before the final clip, `osqp_iter` (B,).
    """

    def __init__(
        self,
        robot: ArmParams,
        obstacle: ArmParams,
        config: SSAConfig = SSAConfig(),
        robot_columns: Sequence[int] = (0, 1, 2, 3),
        obstacle_columns: Sequence[int] = (4, 5, 6, 7),
    ):
        self.robot, self.obstacle, self.config = robot, obstacle, config
        pairs = ArmPairIndex(
            robot,
            obstacle,
            config.d_min,
            config.k,
            config.witness_motion,
            robot_columns,
            obstacle_columns,
            config.index_backend,
        )
        self.robot_columns, self.obstacle_columns = pairs.robot_columns, pairs.obstacle_columns
        self.index = pairs.index
        self.ssa_rows = SSARows(pairs, config.eta)
        super().__init__(self.ssa_rows, SSAQP(robot.torque_low, robot.torque_high, config))

    def constraints(self, state: np.ndarray) -> tuple[IndexTerms, np.ndarray, np.ndarray, np.ndarray]:
        """Index terms and the QP rows: g (B, 4, 2), h (B, 4), active (B, 4) with g·u <= h where active."""
        terms, rows = self.ssa_rows.terms_and_rows(check_batch("state", state))
        return terms, rows.g, rows.h, rows.active

    # -- the same QP in cvxpy --
    def cvxpy_problem(
        self,
        state_row: np.ndarray,
        nominal_row: np.ndarray,
        relaxed: bool | None = None,
        extra_constraints: Callable | None = None,
    ):
        """The QP of one state (n,) and nominal action (2,) as an `SSACvxpyQP`; relaxed=None picks
        the relaxed form exactly when the hard QP is infeasible."""
        x = np.asarray(state_row, dtype=float).reshape(1, -1)
        _, g, h, active = self.constraints(x)
        if relaxed is None:
            relaxed = not bool(self.qp.feasible(g, h, active)[0])
        return ssa_cvxpy_problem(
            g[0],
            h[0],
            active[0],
            np.asarray(nominal_row, float).reshape(-1),
            (self.low, self.high),
            self.qp.w,
            relaxed=relaxed,
            extra_constraints=extra_constraints,
        )
