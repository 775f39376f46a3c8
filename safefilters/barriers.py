"""Barrier functions `h(x)` on a control-affine system and their Lie derivatives, batched.

A barrier is one or more rows `h_i(x)` with `h_i >= 0` safe (e.g. one row per obstacle). Along
`ẋ = f(x) + g(x) u`:

- relative degree 1: `ḣ = L_f h + L_g h · u`;
- relative degree 2 (`L_g h ≡ 0`): `ḣ = L_f h` and `ḧ = L_f² h + L_g L_f h · u`.

`SymbolicBarrier` takes `h` as a CasADi expression of the system's symbolic state
(`system.symbolic().x`) and derives these terms exactly with CasADi's algorithmic differentiation
(never finite differences); all rows and terms of a whole batch come from one mapped CasADi call.
`FunctionBarrier` takes `h` and its Jacobian as numpy callables instead (relative degree 1 only: the
second derivatives it would need for degree 2 are not asked of the user).

The relative degree is declared or detected from the expressions: a row's `L_g h` (or `L_g L_f h`)
counts as zero when CasADi proves it identically zero (structural zeros and constant folding). A
degree-1 request with `L_g h ≡ 0` and a degree-2 request with `L_g h ≢ 0` or `L_g L_f h ≡ 0` are
refused. Where `L_g h` is not identically zero but vanishes at some states (e.g. the distance of a
kinematic unicycle's centre, which `v` moves only along its heading), nothing is provable from the
expression: the declared degree is taken, and the QP rows are then empty (`‖L_g h‖ = 0`) at those
states, which the QP layer leaves out and reports.

Anything with `rows`, `relative_degree`, `action_dim` and `evaluate(state) -> BarrierTerms` is a
barrier to the CBF filters (`safefilters.cbf`), e.g. the arm's capsule-pair barriers
(`safefilters.systems.arm_pair`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .casadi_map import MappedFunction
from .interface import check_batch

__all__ = ["BarrierTerms", "FunctionBarrier", "SymbolicBarrier", "detect_relative_degree", "lie_derivatives"]


@dataclass
class BarrierTerms:
    """A barrier's rows and Lie derivatives for a batch: `value` (B, k) = h, `lf` (B, k) = L_f h;
    degree 1: `lg` (B, k, m) = L_g h; degree 2: `lf2` (B, k) = L_f² h, `lglf` (B, k, m) = L_g L_f h."""

    value: np.ndarray
    lf: np.ndarray
    lg: np.ndarray | None = None
    lf2: np.ndarray | None = None
    lglf: np.ndarray | None = None


def lie_derivatives(h: ca.SX, x: ca.SX, f: ca.SX, g: ca.SX) -> tuple[ca.SX, ca.SX]:
    """(L_f h (k, 1), L_g h (k, m)) of the column expression h, exactly (CasADi's Jacobian)."""
    jac = ca.jacobian(h, x)
    return ca.mtimes(jac, f), ca.mtimes(jac, g)


def _zero_rows(a: ca.SX) -> np.ndarray:
    """Per row, whether CasADi proves it identically zero."""
    return np.array([bool(ca.SX(a[i, :]).is_zero()) for i in range(a.shape[0])], dtype=bool)


def detect_relative_degree(h: ca.SX, x: ca.SX, f: ca.SX, g: ca.SX) -> np.ndarray:
    """Per row of h, the relative degree (1 or 2) provable from the expressions; 0 where even
    L_g L_f h is identically zero (degree above 2, or a row no action can ever change)."""
    lf, lg = lie_derivatives(h, x, f, g)
    _, lglf = lie_derivatives(lf, x, f, g)
    one, two = ~_zero_rows(lg), ~_zero_rows(lglf)
    return np.where(one, 1, np.where(two, 2, 0))


def _column(h, name: str) -> ca.SX:
    h = ca.SX(h)
    if h.shape[1] != 1 and h.shape[0] == 1:
        h = h.T
    if h.shape[1] != 1 or h.shape[0] < 1:
        raise ValueError(f"{name}: h must be a scalar or a column of rows, got shape {h.shape}")
    return h


class SymbolicBarrier:
    """Barrier rows `h(x)` (h >= 0 safe) given as a CasADi expression of `system.symbolic().x`.

    `relative_degree` 1 or 2 is checked against the expressions (see the module docstring); None
    detects it (every row must share one degree: give rows of another degree as a second barrier).
    `evaluate(state (B, n))` returns `BarrierTerms` for the whole batch in one mapped call.
    """

    def __init__(self, system, h, relative_degree: int | None = None, name: str = "barrier"):
        dyn = system.symbolic() if hasattr(system, "symbolic") else None
        if dyn is None:
            raise ValueError(f"{name}: the system has no symbolic form; use FunctionBarrier (numpy h and Jacobian)")
        if relative_degree not in (None, 1, 2):
            raise ValueError(f"{name}: relative_degree must be 1, 2 or None (detect), got {relative_degree!r}")
        x, f, g = dyn.x, dyn.f, dyn.g
        h = _column(h, name)
        try:
            ca.Function(f"{name}_check", [x], [h])
        except RuntimeError as e:
            raise ValueError(f"{name}: h must be an expression of the system's state symbol only ({e})") from None
        degrees = detect_relative_degree(h, x, f, g)
        self.relative_degree = self._settle_degree(degrees, relative_degree, name)
        lf, lg = lie_derivatives(h, x, f, g)
        if self.relative_degree == 1:
            out = ca.horzcat(h, lf, lg)
        else:
            lf2, lglf = lie_derivatives(lf, x, f, g)
            out = ca.horzcat(h, lf, lf2, lglf)
        self.name, self.rows, self.state_dim, self.action_dim = name, int(h.shape[0]), int(x.shape[0]), int(g.shape[1])
        self.expression = h
        self._terms = MappedFunction(
            ca.Function(f"{name}_terms", [x], [ca.densify(out)])
        )  # dense: the map writes every entry

    @staticmethod
    def _settle_degree(degrees: np.ndarray, declared: int | None, name: str) -> int:
        if declared == 1 and not np.all(degrees == 1):
            rows = np.flatnonzero(degrees != 1).tolist()
            raise ValueError(f"{name}: relative degree 1 declared, but L_g h is identically zero in rows {rows}")
        if declared == 2 and not np.all(degrees == 2):
            ones, zeros = np.flatnonzero(degrees == 1).tolist(), np.flatnonzero(degrees == 0).tolist()
            raise ValueError(
                f"{name}: relative degree 2 declared, but L_g h is not identically zero in rows {ones} "
                f"and L_g L_f h is identically zero in rows {zeros}"
            )
        if np.any(degrees == 0):
            raise ValueError(
                f"{name}: L_g h and L_g L_f h are identically zero in rows {np.flatnonzero(degrees == 0).tolist()} "
                "(relative degree above 2, or no action moves them)"
            )
        if np.unique(degrees).size != 1:
            raise ValueError(f"{name}: rows have different relative degrees {degrees.tolist()}; split them")
        return int(degrees[0])

    def evaluate(self, state: np.ndarray) -> BarrierTerms:
        x = check_batch("state", state, self.state_dim)
        out = self._terms(x)  # (B, k, columns)
        m = self.action_dim
        if self.relative_degree == 1:
            return BarrierTerms(out[:, :, 0], out[:, :, 1], lg=out[:, :, 2 : 2 + m])
        return BarrierTerms(out[:, :, 0], out[:, :, 1], lf2=out[:, :, 2], lglf=out[:, :, 3 : 3 + m])


class FunctionBarrier:
    """Barrier rows from numpy callables, relative degree 1: `h(x)` (B, n) -> (B, k) and its Jacobian
    `jacobian(x)` (B, n) -> (B, k, n); `L_f h = ∂h/∂x f(x)` and `L_g h = ∂h/∂x g(x)` use the system's
    batched `f` and `g`. The Jacobian is the user's (exact if theirs is); it is not checked."""

    relative_degree = 1

    def __init__(self, system, h: Callable, jacobian: Callable, rows: int, name: str = "barrier"):
        if int(rows) != rows or rows < 1:
            raise ValueError(f"{name}: rows must be a positive whole number, got {rows!r}")
        self.system, self.h, self.jacobian, self.rows, self.name = system, h, jacobian, int(rows), name
        self.state_dim, self.action_dim = int(system.state_dim), int(system.action_dim)

    def evaluate(self, state: np.ndarray) -> BarrierTerms:
        x = check_batch("state", state, self.state_dim)
        b, k, n = x.shape[0], self.rows, self.state_dim
        value, jac = np.asarray(self.h(x), dtype=float), np.asarray(self.jacobian(x), dtype=float)
        if value.shape != (b, k) or jac.shape != (b, k, n):
            raise ValueError(
                f"{self.name}: h must return ({b}, {k}) and jacobian ({b}, {k}, {n}), got {value.shape}, {jac.shape}"
            )
        with np.errstate(over="ignore", invalid="ignore"):
            lf = np.einsum("bkn,bn->bk", jac, self.system.f(x))
            lg = np.einsum("bkn,bnm->bkm", jac, self.system.g(x))
        return BarrierTerms(value, lf, lg=lg)
