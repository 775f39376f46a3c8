"""The Safe Set Algorithm on any control-affine system: a safety index φ(x) and its QP rows.

The SSA (Liu & Tomizuka 2014) keeps `φ̇ <= −η` wherever `φ >= 0` (φ >= 0: unsafe or about to be).
With `φ̇ = L_f φ + L_g φ · u` each index row gives the half-plane `L_g φ · u <= −η − L_f φ`, active
where φ >= 0 (a NaN φ counts as active: fail closed). `SSARows` turns any index with
`evaluate(state) -> terms` (fields `phi`, `lf`, `lg`, all (B, P[, m])) into those rows: the arm's
`CapsulePairIndex` (through `safefilters.ssa.SSAFilter`) and `SymbolicSafetyIndex` here are two.

`SymbolicSafetyIndex` takes φ as a CasADi expression of the system's state, or builds the classic
index from a distance `d(x)` (one row per obstacle): `φ = D² − d² − k ḋ` with `ḋ = L_f d`, which
needs `L_g d ≡ 0` when k > 0 (relative degree 2: a double integrator's distance, not a kinematic
unicycle's, whose index must use k = 0). The Lie derivatives are CasADi's, exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .barriers import SymbolicBarrier, lie_derivatives
from .interface import check_number
from .row_filter import ConstraintRows, QPFilterConfig, RowQPFilter, make_qp

__all__ = ["PhiTerms", "SSARows", "SafetyIndexConfig", "SymbolicSafetyIndex", "index_ssa_filter"]


@dataclass
class PhiTerms:
    """φ (B, P), L_f φ (B, P) and L_g φ (B, P, m) of a safety index."""

    phi: np.ndarray
    lf: np.ndarray
    lg: np.ndarray


@dataclass(frozen=True)
class SafetyIndexConfig(QPFilterConfig):
    """SSA rows on a user's index: the decrease rate η where φ >= 0, and the QP fields."""

    eta: float = 0.1  # φ units per second: required decrease rate of φ where φ >= 0

    def __post_init__(self):
        check_number("eta", self.eta, 0.0)
        super().__post_init__()


class SSARows:
    """`RowSource`: `L_g φ_i · u <= −η − L_f φ_i` where φ_i >= 0. Safety value max_i φ_i (φ >= 0
    unsafe, the SSA's sign); extras `phi` (B, P) and `active` (B, P); emergency priority φ."""

    def __init__(self, index, eta: float):
        check_number("eta", eta, 0.0)
        self.index, self.eta, self.rows = index, float(eta), int(index.rows)

    def terms_and_rows(self, state: np.ndarray):
        """The index terms and the rows g = L_g φ, h = −η − L_f φ, active = not φ < 0."""
        with np.errstate(over="ignore", invalid="ignore"):  # huge speeds overflow: rows with inf/NaN fail over
            terms = self.index.evaluate(state)
            h = -self.eta - terms.lf
        active = ~(terms.phi < 0)  # a NaN φ counts as active (fail closed)
        rows = ConstraintRows(
            terms.lg, h, active, terms.phi.max(axis=1), priority=terms.phi, extras={"phi": terms.phi, "active": active}
        )
        return terms, rows

    def constraint_rows(self, state: np.ndarray) -> ConstraintRows:
        return self.terms_and_rows(state)[1]


class SymbolicSafetyIndex:
    """A safety index φ(x) (rows, φ >= 0 unsafe) on a system with a symbolic form.

    Give `phi` (a CasADi expression of `system.symbolic().x`), or use `from_distance`. `evaluate`
    returns `PhiTerms` for a batch in one mapped CasADi call.
    """

    def __init__(self, system, phi, name: str = "safety_index"):
        self.barrier = SymbolicBarrier(system, phi, relative_degree=1, name=name)
        self.rows, self.action_dim = self.barrier.rows, self.barrier.action_dim

    @classmethod
    def from_distance(cls, system, distance, safe_distance, k: float, name: str = "safety_index"):
        """φ_i = D_i² − d_i² − k ḋ_i per row of the distance expression d(x) (`safe_distance` D: one
        number, or one per row), with ḋ = L_f d exact; k > 0 needs L_g d ≡ 0 (else ḋ would depend
        on the action)."""
        dyn = system.symbolic() if hasattr(system, "symbolic") else None
        if dyn is None:
            raise ValueError(f"{name}: the system has no symbolic form")
        d = ca.SX(distance)
        d = d.T if d.shape[0] == 1 and d.shape[1] > 1 else d
        big_d = np.broadcast_to(np.asarray(safe_distance, dtype=float), (d.shape[0],))
        for i, v in enumerate(big_d):
            check_number(f"safe_distance[{i}]", float(v), 0.0)
        check_number("k", k, 0.0)
        d_dot, lg_d = lie_derivatives(d, dyn.x, dyn.f, dyn.g)
        if k > 0 and not ca.SX(lg_d).is_zero():
            raise ValueError(f"{name}: k > 0 needs a distance of relative degree 2 (L_g d ≡ 0); use k = 0 here")
        return cls(system, ca.DM(big_d**2) - d * d - k * d_dot, name)

    def evaluate(self, state: np.ndarray) -> PhiTerms:
        t = self.barrier.evaluate(state)
        assert t.lg is not None  # a relative-degree-1 barrier's terms carry L_g
        return PhiTerms(t.value, t.lf, t.lg)


def index_ssa_filter(index, low, high, config: SafetyIndexConfig = SafetyIndexConfig()) -> RowQPFilter:
    """The SSA filter of any index (`evaluate(state) -> terms` with phi, lf, lg; `rows`) in the
    action box [low, high]: a `RowQPFilter` over `SSARows`."""
    return RowQPFilter(SSARows(index, config.eta), make_qp(low, high, config, index.rows))
