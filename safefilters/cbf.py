"""Control-barrier-function QP filters: the CBF-QP (relative degree 1) and the HOCBF (degree 2).

Barrier rows h_i(x) with the sign convention h >= 0 safe (`safefilters.barriers`). Per batch item:

- CBF-QP (Ames et al. 2017): `min ||u − u_nom||²_W s.t. L_f h_i + L_g h_i · u >= −α h_i` for every
  row, in the action box; α > 0 a linear class-K gain (1/s).
- HOCBF (Xiao & Belta 2019; exponential CBF, Nguyen & Sreenath 2016) for relative degree 2:
  ψ₁ = ḣ + α₁ h and `ψ̇₁ + α₂ ψ₁ >= 0`, i.e.
  `L_f² h_i + L_g L_f h_i · u + (α₁ + α₂) L_f h_i + α₁ α₂ h_i >= 0` for every row.

Every row is always active (a CBF constrains the safe set's interior too). The rows are handed to
`safefilters.qp.HalfPlaneQP` as `g·u <= c` with g = −(the action coefficient) and c = the rest, so
statuses and fallbacks are exactly those it reports: passthrough where u_nom meets every row,
solved, relaxed (infeasible: least worst violation, then nearest), failed (a non-finite row: the
emergency box corner that serves the row of smallest h). The report's safety value is min_i h_i
(h >= 0 safe; NaN where a row is NaN); extras `barrier` (B, P) = h and `residual` (B, P) = g·u − c
of each row (<= 0 met), with the QP's other diagnostics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .interface import check_number
from .row_filter import ConstraintRows, QPFilterConfig, RowQPFilter, make_qp

__all__ = ["CBFConfig", "CBFFilter", "CBFRows", "HOCBFConfig", "HOCBFFilter", "HOCBFRows"]


@dataclass(frozen=True)
class CBFConfig(QPFilterConfig):
    """CBF-QP gain and QP fields."""

    alpha: float = 1.0  # 1/s: linear class-K gain, ḣ >= −α h (larger lets h approach 0 faster)

    def __post_init__(self):
        check_number("alpha", self.alpha, 0.0, strict_low=True)
        super().__post_init__()


@dataclass(frozen=True)
class HOCBFConfig(QPFilterConfig):
    """HOCBF gains (ψ₁ = ḣ + α₁ h, ψ̇₁ >= −α₂ ψ₁) and QP fields."""

    alpha1: float = 1.0  # 1/s
    alpha2: float = 1.0  # 1/s

    def __post_init__(self):
        check_number("alpha1", self.alpha1, 0.0, strict_low=True)
        check_number("alpha2", self.alpha2, 0.0, strict_low=True)
        super().__post_init__()


def _rows(value, coeff, rest) -> ConstraintRows:
    """`rest + coeff·u >= 0` per row as `g·u <= c` (g = −coeff, c = rest), all rows active."""
    active = np.ones(value.shape, bool)  # NaN in a row propagates to the safety value and fails that item over
    return ConstraintRows(-coeff, rest, active, value.min(axis=1), priority=-value, extras={"barrier": value})


def _check_degree(barrier, degree: int, who: str) -> None:
    if getattr(barrier, "relative_degree", None) != degree:
        raise ValueError(
            f"{who} needs a barrier of relative degree {degree}, got {getattr(barrier, 'relative_degree', None)!r}"
        )


class CBFRows:
    """`RowSource` of the CBF-QP: `−L_g h · u <= L_f h + α h` per barrier row."""

    def __init__(self, barrier, alpha: float):
        _check_degree(barrier, 1, "CBFFilter")
        check_number("alpha", alpha, 0.0, strict_low=True)
        self.barrier, self.alpha, self.rows = barrier, float(alpha), int(barrier.rows)

    def constraint_rows(self, state: np.ndarray) -> ConstraintRows:
        with np.errstate(over="ignore", invalid="ignore"):  # overflowing rows fail over in the QP
            t = self.barrier.evaluate(state)
            return _rows(t.value, t.lg, t.lf + self.alpha * t.value)


class HOCBFRows:
    """`RowSource` of the HOCBF: `−L_g L_f h · u <= L_f² h + (α₁ + α₂) L_f h + α₁ α₂ h` per row."""

    def __init__(self, barrier, alpha1: float, alpha2: float):
        _check_degree(barrier, 2, "HOCBFFilter")
        check_number("alpha1", alpha1, 0.0, strict_low=True)
        check_number("alpha2", alpha2, 0.0, strict_low=True)
        self.barrier, self.rows = barrier, int(barrier.rows)
        self.alpha1, self.alpha2 = float(alpha1), float(alpha2)

    def constraint_rows(self, state: np.ndarray) -> ConstraintRows:
        a1, a2 = self.alpha1, self.alpha2
        with np.errstate(over="ignore", invalid="ignore"):
            t = self.barrier.evaluate(state)
            return _rows(t.value, t.lglf, t.lf2 + (a1 + a2) * t.lf + a1 * a2 * t.value)


class CBFFilter(RowQPFilter):
    """The CBF-QP filter (`SafetyFilter`) of a relative-degree-1 barrier in the box [low, high]."""

    def __init__(self, barrier, low, high, config: CBFConfig = CBFConfig()):
        self.config = config
        super().__init__(CBFRows(barrier, config.alpha), make_qp(low, high, config, barrier.rows))


class HOCBFFilter(RowQPFilter):
    """The HOCBF filter (`SafetyFilter`) of a relative-degree-2 barrier in the box [low, high]."""

    def __init__(self, barrier, low, high, config: HOCBFConfig = HOCBFConfig()):
        self.config = config
        rows = HOCBFRows(barrier, config.alpha1, config.alpha2)
        super().__init__(rows, make_qp(low, high, config, barrier.rows))
