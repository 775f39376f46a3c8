"""A batch of small QPs `min ||u − u_nom||²_W s.t. g_k·u <= h_k (active k), low <= u <= high`.

The generic solver part of a QP safety filter: it knows rows, not where they come from, so any
safety index that yields half-planes in the action (SSA, a CBF) can use it. Here: the box as rows,
row normalisation, an exact 2-D feasibility check, the settings, and `HalfPlaneQP`, which decides
per item between passthrough, the hard QP, its slack relaxation and a documented emergency action.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .interface import STATUS_FAILED, STATUS_PASSTHROUGH, STATUS_RELAXED, STATUS_SOLVED, clip_to_box
from .qp_osqp import OSQP_SOLVED, OSQP_SOLVED_INACCURATE, BlockQP, PerItemQP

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


def box_rows(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The box as rows a·u <= b: (2m, m), (2m,)."""
    m = low.size
    eye = np.eye(m)
    return np.concatenate([eye, -eye]), np.concatenate([high, -low])


def normalize_rows(g: np.ndarray, h: np.ndarray, active: np.ndarray, low: np.ndarray, high: np.ndarray,
                   min_norm: float = 1e-12):
    """The active rows scaled to unit ‖g‖: the same half-planes, much better conditioned for OSQP.

    Returns (g_n, h_n, usable, blocked). `usable` = active rows with ‖g‖ > min_norm (rows no torque
    can change are left out of the QP); `blocked` = such rows that are violated (h < 0: infeasible
    whatever u is). h_n is floored at −2 max‖u‖ over the box: a half-plane that far outside the box
    is infeasible either way, and the floor keeps the relaxed QP's numbers bounded.
    """
    norm = np.linalg.norm(g, axis=-1)
    usable = active & (norm > min_norm)
    safe = np.where(usable, norm, 1.0)
    gn = np.where(usable[..., None], g / safe[..., None], 0.0)
    floor = -2.0 * float(np.linalg.norm(np.maximum(np.abs(low), np.abs(high))))
    hn = np.where(usable, np.maximum(h / safe, floor), 0.0)
    return gn, hn, usable, active & ~usable & (h < 0)


def feasible_2d(g: np.ndarray, h: np.ndarray, active: np.ndarray, low: np.ndarray, high: np.ndarray,
                tol: float = 1e-9) -> np.ndarray:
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
    resid = np.einsum("brm,bcm->bcr", a, cand) - b[:, None, :]
    size = np.abs(cand).max(-1, keepdims=True)
    row_scale = 1.0 + np.abs(b)[:, None, :] + np.linalg.norm(a, axis=-1)[:, None, :] * size
    inside = (resid <= tol * row_scale).all(-1) & ok
    return inside.any(-1)




@dataclass(frozen=True)
class QPSettings:
    """How `HalfPlaneQP` weighs, relaxes and solves its QPs (a safety filter's config supplies them)."""

    weights: tuple = (1.0, 1.0)  # W: the diagonal (one weight per action) or a full symmetric PD matrix
    slack_weight: float = 100.0  # ρ on the squared slack (action-space distance) of the relaxed QP
    eps_abs: float = 1e-8  # OSQP absolute tolerance (solutions are then polished)
    eps_rel: float = 1e-8  # OSQP relative tolerance
    max_iter: int = 20000  # OSQP iteration cap
    polish: bool = True  # OSQP solution polishing (exact active-set solve after ADMM)
    feasibility_tol: float = 1e-9  # relative tolerance of the exact per-item feasibility check
    constraint_tol: float = 1e-6  # a solved item's hard constraints must hold to this, else it is re-solved
    layout: str = "per_item"  # "per_item": one OSQP problem per item; "block": one block-diagonal problem

    def __post_init__(self):
        if self.slack_weight <= 0:
            raise ValueError(f"slack_weight must be > 0, got {self.slack_weight}")
        if self.layout not in ("block", "per_item"):
            raise ValueError(f"layout must be 'block' or 'per_item', got {self.layout!r}")


class HalfPlaneQP:
    """A batch of QPs `min ||u − u_nom||²_W s.t. g_k·u <= h_k (active k), low <= u <= high`, m = 2.

    Give it the rows (`rows` per item) and it returns the actions, per-item statuses and
    diagnostics. OSQP problems are set up once (per batch size for
    the block layout, per item slot on its first QP for the per-item layout) and afterwards only
    updated (q, u, A's values) and warm-started from the previous solution. Per item:

    - the nominal action is in the box and meets every active row (or no row is active): the
      nominal action itself, `STATUS_PASSTHROUGH`, no QP solved. With no active row and a nominal
      action outside the box, the box clip (the QP's answer for a diagonal W; the box is the
      actuator's, not a safety constraint), also `STATUS_PASSTHROUGH`;
    - feasible (exact vertex check, `feasible_2d`): the hard QP, `STATUS_SOLVED`;
    - infeasible, or the hard answer fails the `constraint_tol` check: the slack-relaxed QP,
      `STATUS_RELAXED`, fallback;
    - OSQP fails on the relaxed QP too: the emergency box corner minimising the most critical row
      (`priority`, default the row most violated by the nominal action), `STATUS_FAILED`, fallback.
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, settings: QPSettings, rows: int):
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        if self.low.shape != (2,) or self.high.shape != (2,) or np.any(self.low > self.high):
            raise ValueError(f"the box must be two (2,) vectors with low <= high, got {low}, {high}")
        self.settings, self.rows = settings, int(rows)
        self.w = weight_matrix(settings.weights, 2)
        self._qps: dict[int, object] = {}

    def osqp_settings(self) -> dict:
        c = self.settings
        return dict(verbose=False, eps_abs=c.eps_abs, eps_rel=c.eps_rel, max_iter=c.max_iter,
                    polishing=c.polish, polish_refine_iter=5, warm_starting=True, eps_prim_inf=1e-9,
                    eps_dual_inf=1e-9, adaptive_rho_interval=25)  # 25: OSQP's 50 stalls on some items

    def problem(self, batch: int):
        """The OSQP problem(s) for this batch size, set up on first use and then reused."""
        qp = self._qps.get(batch)
        if qp is None:
            cls = BlockQP if self.settings.layout == "block" else PerItemQP
            qp = self._qps[batch] = cls(batch, self.rows, self.w, self.settings.slack_weight, self.low, self.high,
                                        self.osqp_settings())
        return qp

    def reset(self) -> None:
        """Forget the problems and their warm starts."""
        self._qps.clear()

    def solve(self, g: np.ndarray, h: np.ndarray, active: np.ndarray, nominal: np.ndarray,
              priority: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
        """g (B, P, 2), h (B, P), active (B, P) bool, nominal (B, 2) -> action (B, 2), info.

        info: `status` (B,) STATUS_*, `fallback` (B,), `violation` (B,), `residual` (B, P) (NaN where
        inactive), `box_violation` (B,) of the solver's answer before the final clip, `osqp_iter` (B,).
        """
        bsz, npair = h.shape
        if g.shape != (bsz, npair, 2) or active.shape != (bsz, npair) or nominal.shape != (bsz, 2):
            raise ValueError(f"inconsistent QP shapes g {g.shape}, h {h.shape}, active {active.shape}, "
                             f"nominal {nominal.shape}")
        if npair != self.rows:
            raise ValueError(f"this QP takes {self.rows} constraint rows per item, got {npair}")
        low, high = self.low, self.high
        in_box = np.all((nominal >= low) & (nominal <= high), axis=1)
        meets = np.all(~active | (np.einsum("bpm,bm->bp", g, nominal) <= h), axis=1)
        action = clip_to_box(nominal, low, high)
        status = np.full(bsz, STATUS_PASSTHROUGH, dtype=object)
        fallback = np.zeros(bsz, bool)
        iters = np.zeros(bsz, int)
        box_violation = np.zeros(bsz)
        need = active.any(1) & ~(in_box & meets)
        if need.any():
            gn, hn, usable, blocked = normalize_rows(g, h, active, low, high)
            feasible = np.zeros(bsz, bool)
            feasible[need] = self._feasible(gn[need], hn[need], usable[need], blocked[need])
            u_qp, it, done, relaxed = self._solve(bsz, need, gn, hn, usable, need & ~feasible, nominal, g, h, active)
            iters[need] = it[need]
            box_violation[need] = np.maximum(u_qp[need] - high, low - u_qp[need]).clip(min=0).max(axis=1)
            ok = need & done
            action[ok] = np.clip(u_qp[ok], low, high)
            status[ok & ~relaxed] = STATUS_SOLVED
            status[ok & relaxed] = STATUS_RELAXED
            fallback[ok & relaxed] = True
            failed = need & ~done
            if failed.any():
                if priority is None:
                    priority = np.where(active, np.einsum("bpm,bm->bp", g, nominal) - h, -np.inf)
                action[failed] = self.emergency_action(g[failed], np.where(active, priority, -np.inf)[failed],
                                                       action[failed])
                status[failed] = STATUS_FAILED
                fallback[failed] = True
        if not (np.all(np.isfinite(action)) and np.all(action >= low - BOX_TOL) and np.all(action <= high + BOX_TOL)):
            raise AssertionError("HalfPlaneQP produced an action outside the torque box")  # never expected
        resid = np.where(active, np.einsum("bpm,bm->bp", g, action) - h, np.nan)
        violation = np.where(active, resid, 0.0).clip(min=0).max(axis=1)
        return action, {"status": status, "fallback": fallback, "violation": violation, "residual": resid,
                        "box_violation": box_violation, "osqp_iter": iters}

    def feasible(self, g: np.ndarray, h: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Whether each item's hard QP is feasible (B,), the exact check the solver uses."""
        gn, hn, usable, blocked = normalize_rows(g, h, active, self.low, self.high)
        return self._feasible(gn, hn, usable, blocked)

    def _feasible(self, gn, hn, usable, blocked):
        return feasible_2d(gn, hn, usable, self.low, self.high, self.settings.feasibility_tol) & ~blocked.any(1)

    def _solve(self, bsz, need, gn, hn, usable, relaxed, u_nom, g, h, active):
        """Solve the (row-normalised) QPs of `need`; accept an item when its answer meets its rows.

        Items rejected on the first solve (solver trouble near the feasibility boundary, or a block
        problem declared infeasible as a whole) are solved again in relaxed form; what still fails
        is left to the emergency action (done = False). Returns u, iterations, done, relaxed.
        """
        qp = self.problem(bsz)
        u, _, st, it = qp.solve(need, gn, hn, usable, relaxed, u_nom)
        done = need & self._acceptable(u, st, [(gn, hn, usable), (g, h, active)], relaxed)
        retry = need & ~done
        if retry.any():
            relaxed = relaxed | retry
            u2, _, st2, it2 = qp.solve(retry, gn, hn, usable, relaxed, u_nom)
            u[retry], it[retry] = u2[retry], it[retry] + it2[retry]
            done |= retry & self._acceptable(u2, st2, [], relaxed)
        return u, it, done, relaxed

    def _acceptable(self, u, st, rows, relaxed):
        """Finite, in the box (to tolerance), solved, and (hard items) every row met to tolerance."""
        tol = self.settings.constraint_tol
        finite = np.all(np.isfinite(u), axis=1)
        uc = np.where(np.isfinite(u), u, 0.0)
        ok = finite & np.all((uc >= self.low - tol) & (uc <= self.high + tol), axis=1)
        ok &= (st == OSQP_SOLVED) | (st == OSQP_SOLVED_INACCURATE)
        for g, h, act in rows:
            resid = np.where(act, np.einsum("bpm,bm->bp", g, uc) - h, -np.inf)
            ok &= relaxed | np.all(resid <= tol, axis=1)
        return ok

    def emergency_action(self, g: np.ndarray, priority: np.ndarray, current: np.ndarray) -> np.ndarray:
        """Closed form: the box corner minimising g_k·u of the highest-priority row k, per item
        (u_j = low_j where g_kj > 0, high_j where g_kj < 0, `current` where g_kj = 0)."""
        k = priority.argmax(axis=1)
        gk = g[np.arange(k.size), k]
        return np.clip(np.where(gk > 0, self.low, np.where(gk < 0, self.high, current)), self.low, self.high)

