"""A batch of small QPs `min ||u − u_nom||²_W s.t. g_k·u <= h_k (active k), low <= u <= high`.

The generic solver part of a QP safety filter: it knows rows, not where they come from, so any
safety index that yields half-planes in the action (SSA, a CBF) can use it. Here: row
normalisation, an exact 2-D feasibility check, the settings, and `HalfPlaneQP`, which decides per
item between passthrough, the hard QP, its lexicographic relaxation and a documented emergency
action. The QPs are solved exactly by active-set enumeration (`safefilters.qp_exact`, the default,
m = 2) or by OSQP (`safefilters.qp_osqp`, `solver="osqp"`, any m: for m != 2 the feasibility check
and the relaxation's first stage are the least-violation LP, `least_violation`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .interface import (
    STATUS_CLIPPED,
    STATUS_FAILED,
    STATUS_PASSTHROUGH,
    STATUS_RELAXED,
    STATUS_SOLVED,
    check_number,
    clip_to_box,
)
from .qp_exact import box_rows, min_max_violation_2d, solve_qp_2d, solve_relaxed_2d  # noqa: F401
from .qp_osqp import OSQP_SOLVED, OSQP_SOLVED_INACCURATE, BlockQP, PerItemQP, osqp_options

BOX_TOL = 1e-9  # the final action is within this of the box (it is clipped, then asserted)


def weight_matrix(weights, m: int) -> np.ndarray:
    """W as an (m, m) symmetric positive-definite matrix from a diagonal or a full matrix."""
    w = np.asarray(weights, dtype=float)
    if w.ndim == 1:
        if w.shape != (m,):
            raise ValueError(f"weights must have {m} entries (the diagonal of W), got {w.shape}")
        w = np.diag(w)
    if w.shape != (m, m) or not np.allclose(w, w.T) or not np.all(np.isfinite(w)):
        raise ValueError(f"W must be a finite symmetric ({m}, {m}) matrix, got {w.tolist()}")
    if np.linalg.eigvalsh(w).min() <= 0:
        raise ValueError("W must be positive definite")
    return w


def normalize_rows(
    g: np.ndarray, h: np.ndarray, active: np.ndarray, low: np.ndarray, high: np.ndarray, min_norm: float = 1e-12
):
    """The active rows scaled to unit ‖g‖: the same half-planes, well conditioned, and a row's
    violation is then the action-space distance to its half-plane.

    Returns (g_n, h_n, usable, blocked). `usable` = active rows with ‖g‖ > min_norm (rows no action
    can change are left out of the QP); `blocked` = such rows that are violated (h < 0: infeasible
    whatever u is). `low`, `high` are unused (kept for callers that pass the box).
    """
    norm = np.linalg.norm(g, axis=-1)
    usable = active & (norm > min_norm)
    safe = np.where(usable, norm, 1.0)
    gn = np.where(usable[..., None], g / safe[..., None], 0.0)
    hn = np.where(usable, h / safe, 0.0)
    return gn, hn, usable, active & ~usable & (h < 0)


def feasible_2d(
    g: np.ndarray, h: np.ndarray, active: np.ndarray, low: np.ndarray, high: np.ndarray, tol: float = 1e-9
) -> np.ndarray:
    """Exactly whether {u in box : g_k·u <= h_k for active k} is non-empty, per item (m = 2 only).

    A non-empty bounded polygon has a vertex where two non-parallel constraint lines meet, so it is
    enough to test every pairwise intersection of the constraint and box lines. g (B, P, 2),
    h (B, P), active (B, P) bool. `tol` is relative to the size of each row.
    """
    bsz, npair, m = g.shape
    if m != 2:
        raise ValueError("feasible_2d needs m = 2")
    ab, bb = box_rows(low, high)
    a = np.concatenate([np.where(active[..., None], g, 0.0), np.broadcast_to(ab, (bsz, 2 * m, m))], 1)
    b = np.concatenate([np.where(active, h, 1.0), np.broadcast_to(bb, (bsz, 2 * m))], 1)
    r = a.shape[1]
    ii, jj = np.triu_indices(r, 1)
    ai, aj, bi, bj = a[:, ii], a[:, jj], b[:, ii], b[:, jj]
    det = ai[..., 0] * aj[..., 1] - ai[..., 1] * aj[..., 0]
    scale = np.linalg.norm(ai, axis=-1) * np.linalg.norm(aj, axis=-1)
    ok = np.abs(det) > 1e-12 * np.maximum(scale, 1e-300)
    det_s = np.where(ok, det, 1.0)
    u0 = (bi * aj[..., 1] - bj * ai[..., 1]) / det_s
    u1 = (ai[..., 0] * bj - aj[..., 0] * bi) / det_s
    cand = np.stack([u0, u1], -1)  # (B, C, 2)
    resid = a[:, None, :, 0] * cand[..., 0:1] + a[:, None, :, 1] * cand[..., 1:2] - b[:, None, :]
    size = np.abs(cand).max(-1, keepdims=True)
    row_scale = 1.0 + np.abs(b)[:, None, :] + np.linalg.norm(a, axis=-1)[:, None, :] * size
    inside = (resid <= tol * row_scale).all(-1) & ok
    return inside.any(-1)


def least_violation(g: np.ndarray, h: np.ndarray, active: np.ndarray, low: np.ndarray, high: np.ndarray):
    """t* = min over the box of max_k (g_k·u − h_k) over active rows, and an action u* attaining it,
    per item ((B,), (B, m)), any m: the LP in (u, t) solved by HiGHS one item at a time (t* = -inf and
    u* the box centre where no row is active; NaN where HiGHS fails). With unit rows t* is the
    action-space distance the worst row is missed by; t* <= 0: feasible."""
    from scipy.optimize import linprog  # loaded only for m != 2 (the planar QP has an exact check)

    m = low.size
    t, u = np.full(len(h), -np.inf), np.tile(0.5 * (low + high), (len(h), 1))
    cost = np.zeros(m + 1)
    cost[-1] = 1.0
    bounds = [(lo, hi) for lo, hi in zip(low, high)] + [(None, None)]
    for i in np.flatnonzero(active.any(1)):  # one LP per item: scipy has no batched LP
        rows = active[i]
        a = np.concatenate([g[i, rows], -np.ones((rows.sum(), 1))], 1)
        res = linprog(cost, A_ub=a, b_ub=h[i, rows], bounds=bounds, method="highs")
        t[i], u[i] = (res.x[-1], res.x[:m]) if res.status == 0 else (np.nan, np.nan)
    return t, u


def nearest_in_rows(w, u_nom, g, h, active, low, high, start):
    """min ||u − u_nom||²_W s.t. g_k·u <= h_k (active k), box, per item, any m, by SLSQP (an active-set
    method: robust on the near-single-point sets a relaxation leaves) started from the feasible
    `start`; where its answer is not finite, misses the rows by more than 1e-9 or is farther than
    `start`, `start` itself."""
    from scipy.optimize import minimize

    out = start.copy()
    for i in range(len(u_nom)):  # one small problem per item (relaxed items only)
        a, b, n = g[i, active[i]], h[i, active[i]], u_nom[i]
        res = minimize(
            lambda u, n=n: (u - n) @ w @ (u - n),
            start[i],
            jac=lambda u, n=n: 2.0 * w @ (u - n),
            bounds=list(zip(low, high)),
            constraints=[{"type": "ineq", "fun": lambda u, a=a, b=b: b - a @ u, "jac": lambda u, a=a: -a}],
            method="SLSQP",
            options={"ftol": 1e-15, "maxiter": 200},
        )
        x = np.clip(res.x, low, high)
        # SLSQP often stops at the optimum saying its line search failed: any finite answer meeting the
        # rows that is no farther than `start` is taken
        ok = (
            np.all(np.isfinite(x))
            and np.all(a @ x - b <= 1e-9)
            and (x - n) @ w @ (x - n) <= (start[i] - n) @ w @ (start[i] - n)
        )
        out[i] = x if ok else start[i]
    return out


@dataclass(frozen=True)
class QPSettings:
    """How `HalfPlaneQP` weighs and solves its QPs (a safety filter's config supplies them)."""

    weights: tuple = (1.0, 1.0)  # W: the diagonal (one weight per action) or a full symmetric PD matrix
    solver: str = "exact"  # "exact": active-set enumeration (m = 2); "osqp": OSQP with `layout` (any m)
    eps_abs: float = 1e-8  # OSQP absolute tolerance (solutions are then polished)
    eps_rel: float = 1e-8  # OSQP relative tolerance
    max_iter: int = 20000  # OSQP iteration cap
    polish: bool = True  # OSQP solution polishing (exact active-set solve after ADMM)
    feasibility_tol: float = 1e-9  # relative tolerance of the exact per-item feasibility check
    constraint_tol: float = 1e-6  # an OSQP answer must meet its rows to this, else the item fails over
    layout: str = "per_item"  # OSQP only: "per_item": one problem per item; "block": one block-diagonal problem

    def __post_init__(self):
        if self.solver not in ("exact", "osqp"):
            raise ValueError(f"solver must be 'exact' or 'osqp', got {self.solver!r}")
        for name in ("eps_abs", "eps_rel", "feasibility_tol", "constraint_tol"):
            check_number(name, getattr(self, name), 0.0, strict_low=True)
        check_number("max_iter", self.max_iter, 1)
        if int(self.max_iter) != self.max_iter:
            raise ValueError(f"max_iter must be a whole number, got {self.max_iter!r}")
        if not isinstance(self.polish, (bool, np.bool_)):
            raise ValueError(f"polish must be True or False, got {self.polish!r}")
        if self.layout not in ("block", "per_item"):
            raise ValueError(f"layout must be 'block' or 'per_item', got {self.layout!r}")
        w = np.asarray(self.weights, dtype=float)
        weight_matrix(w, w.shape[0] if w.ndim in (1, 2) and w.size else 2)  # validates (the QP checks its m)


@dataclass
class _Outcome:
    """What `HalfPlaneQP.solve` decides per item (B,), filled in step by step: the action (B, m), its
    status, whether it is a fallback, the solver's iterations and its answer's distance outside the box."""

    action: np.ndarray
    status: np.ndarray
    fallback: np.ndarray
    iters: np.ndarray
    box_violation: np.ndarray

    @classmethod
    def passthrough(cls, action: np.ndarray, in_box: np.ndarray) -> _Outcome:
        """The box-clipped nominal action: passthrough where the nominal is in the box, clipped elsewhere."""
        bsz = action.shape[0]
        status = np.where(in_box, STATUS_PASSTHROUGH, STATUS_CLIPPED).astype(object)
        return cls(action, status, np.zeros(bsz, bool), np.zeros(bsz, int), np.zeros(bsz))


class HalfPlaneQP:
    """A batch of QPs `min ||u − u_nom||²_W s.t. g_k·u <= h_k (active k), low <= u <= high`; m = 2 with
    the exact solver, any m with OSQP (m != 2: feasibility and the relaxation's least worst violation
    from `least_violation`, then the nearest action at that level by `nearest_in_rows`).

    Give it the rows (`rows` per item) and it returns the actions, per-item statuses and
    diagnostics. Per item:

    - the nominal action is in the box and meets every active row (or no row is active): the
      nominal action itself, `STATUS_PASSTHROUGH`, no QP solved. With no active row and a nominal
      action outside the box, the box clip (the QP's answer for a diagonal W; the box is the
      actuator's, not a safety constraint), `STATUS_CLIPPED`;
    - feasible (exact vertex check, `feasible_2d`): the hard QP, `STATUS_SOLVED`;
    - infeasible: the lexicographic relaxation (least worst violation, in action-space distance
      to the half-planes, then nearest to u_nom), `STATUS_RELAXED`, fallback;
    - an active row with a non-finite entry, or (OSQP only) an answer that is not finite, in the box
      and meeting its rows to `constraint_tol`: the emergency box corner minimising the most critical
      row (`priority`, default the row most violated by the nominal action), `STATUS_FAILED`, fallback.

    With `solver="osqp"` the problems are set up once (per batch size for the block layout, per item
    slot on its first QP for the per-item layout) and then only updated and warm-started.
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, settings: QPSettings, rows: int):
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        m = self.low.size
        if (
            self.low.shape != (m,)
            or self.high.shape != (m,)
            or m < 1
            or not np.all(np.isfinite(self.low))
            or not np.all(np.isfinite(self.high))
            or np.any(self.low > self.high)
        ):
            raise ValueError(f"the box must be two finite (m,) vectors with low <= high, got {low}, {high}")
        if m != 2 and settings.solver != "osqp":
            raise ValueError(f"the exact solver is for m = 2 actions; with m = {m} use solver='osqp'")
        self.settings, self.rows, self.m = settings, int(rows), m
        self.w = weight_matrix(settings.weights, m)
        self._qps: dict[int, object] = {}

    def osqp_settings(self) -> dict:
        return osqp_options(self.settings, polish_refine_iter=5)

    def problem(self, batch: int):
        """The OSQP problem(s) for this batch size, set up on first use and then reused."""
        qp = self._qps.get(batch)
        if qp is None:
            cls = BlockQP if self.settings.layout == "block" else PerItemQP
            qp = self._qps[batch] = cls(batch, self.rows, self.w, self.low, self.high, self.osqp_settings())
        return qp

    def reset(self) -> None:
        """Forget the OSQP problems and their warm starts."""
        self._qps.clear()

    def solve(
        self, g: np.ndarray, h: np.ndarray, active: np.ndarray, nominal: np.ndarray, priority: np.ndarray | None = None
    ) -> tuple[np.ndarray, dict]:
        """g (B, P, m), h (B, P), active (B, P) bool, nominal (B, m) -> action (B, m), info.

        info: `status` (B,) STATUS_*, `fallback` (B,), `violation` (B,), `residual` (B, P) (NaN where
        inactive), `box_violation` (B,) of the solver's answer before the final clip, `osqp_iter` (B,)
        (0 for the exact solver).
        """
        self._check_shapes(g, h, active, nominal)
        low, high = self.low, self.high
        broken = (active & ~(np.isfinite(h) & np.isfinite(g).all(-1))).any(1)  # the index overflowed
        gf, hf = np.where(np.isfinite(g), g, 0.0), np.where(np.isfinite(h), h, 0.0)
        in_box = np.all((nominal >= low) & (nominal <= high), axis=1)
        with np.errstate(over="ignore", invalid="ignore"):
            meets = np.all(~active | (np.einsum("bpm,bm->bp", gf, nominal) <= hf), axis=1)
        out = _Outcome.passthrough(clip_to_box(nominal, low, high), in_box)
        need = active.any(1) & ~(in_box & meets) & ~broken
        failed = broken.copy()
        if need.any():
            failed |= self._solve_needed(need, gf, hf, active, nominal, out)
        if failed.any():
            if priority is None:
                priority = np.einsum("bpm,bm->bp", gf, nominal) - hf
            self._fall_back(failed, g, active, priority, out)
        action = out.action
        if not (np.all(np.isfinite(action)) and np.all(action >= low - BOX_TOL) and np.all(action <= high + BOX_TOL)):
            raise AssertionError("HalfPlaneQP produced an action outside the torque box")  # never expected
        with np.errstate(invalid="ignore", over="ignore"):
            resid = np.where(active, np.einsum("bpm,bm->bp", g, action) - h, np.nan)
        violation = np.where(active, np.nan_to_num(resid, nan=np.inf), 0.0).clip(min=0).max(axis=1)
        return action, {
            "status": out.status,
            "fallback": out.fallback,
            "violation": violation,
            "residual": resid,
            "box_violation": out.box_violation,
            "osqp_iter": out.iters,
        }

    def _check_shapes(self, g: np.ndarray, h: np.ndarray, active: np.ndarray, nominal: np.ndarray) -> None:
        """A ValueError unless g (B, P, m), h (B, P), active (B, P) and nominal (B, m) agree, with P = `rows`."""
        bsz, npair = h.shape
        if g.shape != (bsz, npair, self.m) or active.shape != (bsz, npair) or nominal.shape != (bsz, self.m):
            raise ValueError(
                f"inconsistent QP shapes g {g.shape}, h {h.shape}, active {active.shape}, nominal {nominal.shape}"
            )
        if npair != self.rows:
            raise ValueError(f"this QP takes {self.rows} constraint rows per item, got {npair}")

    def _solve_needed(self, need, gf, hf, active, nominal, out: _Outcome) -> np.ndarray:
        """The QP (hard or relaxed) of the items in `need`, written into `out` where the solver is done;
        returns the items it did not finish (they take the emergency action)."""
        low, high, m = self.low, self.high, self.m
        bsz = need.size
        idx = np.flatnonzero(need)  # only the items that need the QP (typically a few percent)
        with np.errstate(over="ignore", invalid="ignore"):
            gn, hn, usable, blocked = normalize_rows(gf[idx], hf[idx], active[idx], low, high)
            feasible = self._feasible(gn, hn, usable, blocked)
        solve = self._solve_exact if self.settings.solver == "exact" else self._solve_osqp
        with np.errstate(over="ignore", invalid="ignore"):  # rows of ~1e300 (index overflow) may: then not done
            u_i, it_i, done_i, relaxed_i = solve(idx, bsz, feasible, gn, hn, usable, nominal[idx])
        u, it = np.full((bsz, m), np.nan), np.zeros(bsz, int)
        done, relaxed = np.zeros(bsz, bool), np.zeros(bsz, bool)
        u[idx], it[idx], done[idx], relaxed[idx] = u_i, it_i, done_i, relaxed_i
        out.iters[need] = it[need]
        out.box_violation[need] = np.maximum(u[need] - high, low - u[need]).clip(min=0).max(axis=1)
        ok = need & done
        out.action[ok] = np.clip(u[ok], low, high)
        out.status[ok & ~relaxed] = STATUS_SOLVED
        out.status[ok & relaxed] = STATUS_RELAXED
        out.fallback[ok & relaxed] = True
        return need & ~done

    def _fall_back(self, failed, g: np.ndarray, active: np.ndarray, priority: np.ndarray, out: _Outcome) -> None:
        """The emergency action of the `failed` items into `out`, for their most critical active row."""
        priority = np.where(np.isfinite(priority), priority, np.inf)  # overflowed pairs come first
        out.action[failed] = self.emergency_action(
            g[failed], np.where(active, priority, -np.inf)[failed], out.action[failed]
        )
        out.status[failed] = STATUS_FAILED
        out.fallback[failed] = True

    def feasible(self, g: np.ndarray, h: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Whether each item's hard QP is feasible (B,), the exact check the solver uses."""
        gn, hn, usable, blocked = normalize_rows(g, h, active, self.low, self.high)
        return self._feasible(gn, hn, usable, blocked)

    def _feasible(self, gn, hn, usable, blocked):
        if self.m != 2:
            return (least_violation(gn, hn, usable, self.low, self.high)[0] <= self._level_tol(hn)) & ~blocked.any(1)
        return feasible_2d(gn, hn, usable, self.low, self.high, self.settings.feasibility_tol) & ~blocked.any(1)

    def _level_tol(self, hn):
        """The least-violation LP's t* under which an item counts as feasible (m != 2)."""
        return self.settings.feasibility_tol * (1.0 + np.abs(hn).max(axis=1, initial=0.0))

    def _solve_exact(self, idx, bsz, feasible, gn, hn, usable, u_nom):
        """Items `idx` of a batch of `bsz` (arrays already restricted to them): the hard QP where
        feasible, the lexicographic relaxation elsewhere, both exact. Returns u, iterations (zeros),
        done (where u is finite: rows of ~1e300 can overflow) and relaxed."""
        tol = self.settings.feasibility_tol
        u = np.full((idx.size, 2), np.nan)
        hard = np.flatnonzero(feasible)
        if hard.size:
            u[hard], found = solve_qp_2d(
                self.w, u_nom[hard], gn[hard], hn[hard], usable[hard], self.low, self.high, tol
            )
            feasible = feasible.copy()
            feasible[hard[~found]] = False  # the check's tolerance let it through, no candidate did
        relaxed = ~feasible
        soft = np.flatnonzero(relaxed)
        if soft.size:
            u[soft] = solve_relaxed_2d(self.w, u_nom[soft], gn[soft], hn[soft], usable[soft], self.low, self.high, tol)[
                0
            ]
        return u, np.zeros(idx.size, int), np.all(np.isfinite(u), axis=1), relaxed  # non-finite: emergency

    def _solve_osqp(self, idx, bsz, feasible, gn, hn, usable, u_nom):
        """OSQP on the hard QPs (problem slots by batch position, for warm starts); the relaxation of
        infeasible items is the exact 2-D one (its first stage is an LP OSQP would solve poorly on the
        single-point sets it leaves); for m != 2, the least-violation LP, then SLSQP from its answer
        on the rows moved out by its t* (`nearest_in_rows`). An OSQP answer that is not finite, in the
        box, solved and meeting its rows to `constraint_tol` is not done (the caller takes the
        emergency action)."""
        n = idx.size
        u, it = np.full((n, self.m), np.nan), np.zeros(n, int)
        done, relaxed = np.zeros(n, bool), ~feasible
        if self.m != 2 and relaxed.any():  # least worst violation t* (an LP), then the nearest action at t*
            r = np.flatnonzero(relaxed)
            level, start = least_violation(gn[r], hn[r], usable[r], self.low, self.high)
            level = np.maximum(level, 0.0)[:, None]
            u[r] = nearest_in_rows(self.w, u_nom[r], gn[r], hn[r] + level, usable[r], self.low, self.high, start)
            done[r] = np.all(np.isfinite(u[r]), axis=1)  # an LP that failed (NaN): the emergency action
        if feasible.any():
            use = np.zeros(bsz, bool)
            use[idx[feasible]] = True
            g_b, h_b, on_b, nom_b = (np.zeros((bsz,) + a.shape[1:], a.dtype) for a in (gn, hn, usable, u_nom))  # slots
            g_b[idx], h_b[idx], on_b[idx], nom_b[idx] = gn, hn, usable, u_nom
            ub, st, itb = self.problem(bsz).solve(use, g_b, h_b, on_b, nom_b)
            ub, st, itb = ub[idx], st[idx], itb[idx]
            tol = self.settings.constraint_tol
            uc = np.where(np.isfinite(ub), ub, 0.0)
            ok = feasible & np.all(np.isfinite(ub), axis=1) & ((st == OSQP_SOLVED) | (st == OSQP_SOLVED_INACCURATE))
            ok &= np.all((uc >= self.low - tol) & (uc <= self.high + tol), axis=1)
            ok &= np.all(np.where(usable, np.einsum("bpm,bm->bp", gn, uc) - hn, -np.inf) <= tol, axis=1)
            u[feasible], it[feasible], done[feasible] = ub[feasible], itb[feasible], ok[feasible]
        soft = np.flatnonzero(relaxed) if self.m == 2 else np.zeros(0, int)  # m != 2: done above
        if soft.size:
            u[soft] = solve_relaxed_2d(
                self.w,
                u_nom[soft],
                gn[soft],
                hn[soft],
                usable[soft],
                self.low,
                self.high,
                self.settings.feasibility_tol,
            )[0]
            done[soft] = True
        return u, it, done, relaxed

    def emergency_action(self, g: np.ndarray, priority: np.ndarray, current: np.ndarray) -> np.ndarray:
        """Closed form: the box corner minimising g_k·u of the highest-priority row k, per item
        (u_j = low_j where g_kj > 0, high_j where g_kj < 0, `current` where g_kj = 0 or is NaN)."""
        k = priority.argmax(axis=1)
        gk = g[np.arange(k.size), k]
        return np.clip(np.where(gk > 0, self.low, np.where(gk < 0, self.high, current)), self.low, self.high)
