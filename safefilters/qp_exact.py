"""Exact batched solvers for the 2-D QP `min ||u − u_nom||²_W s.t. a_r·u <= b_r, low <= u <= high`.

A strictly convex QP in the plane has its optimum at the W-projection of u_nom onto the affine hull
of its active set, and an active set needs at most two independent rows: the optimum is u_nom
itself, its projection onto one constraint line, or a vertex where two lines meet. All of these
candidates are formed at once for the whole batch (numpy, no loop over items), and the feasible
one with the smallest objective is the answer: exact to rounding, no iterations, nothing to tune.

An infeasible QP is relaxed lexicographically: first the smallest worst violation
v* = min over the box of max_r (a_r·u − b_r) (an LP in (u, v) whose optimum is a vertex: a box
corner, two rows level on a box edge, or three rows level), then the hard QP with every row moved
out by v*. The violation is never traded against the distance to u_nom.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

TIGHT_TOL = 1e-12  # relative residual under which a candidate counts as exactly feasible (rounding only)
PARALLEL_TOL = 1e-12  # |det| / (|a_i| |a_j|) under which two rows count as parallel (no vertex)


def box_rows(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The box as rows a·u <= b: (2m, m), (2m,)."""
    m = low.size
    eye = np.eye(m)
    return np.concatenate([eye, -eye]), np.concatenate([high, -low])


def all_rows(g: np.ndarray, h: np.ndarray, on: np.ndarray, low: np.ndarray, high: np.ndarray):
    """The rows that are on (g (B, P, 2), h (B, P), on (B, P)) followed by the box's four:
    a (B, R, 2), b (B, R), on (B, R); rows that are off are zero with b = 1 (always met)."""
    bsz, _, m = g.shape
    ab, bb = box_rows(low, high)
    a = np.concatenate([np.where(on[..., None], g, 0.0), np.broadcast_to(ab, (bsz, 2 * m, m))], 1)
    b = np.concatenate([np.where(on, h, 1.0), np.broadcast_to(bb, (bsz, 2 * m))], 1)
    return a, b, np.concatenate([on, np.ones((bsz, 2 * m), bool)], 1)


def _solve2(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray):
    """u with a0·u = b0 and a1·u = b1 (Cramer), and where that is well posed (rows not parallel)."""
    det = a0[..., 0] * a1[..., 1] - a0[..., 1] * a1[..., 0]
    scale = np.linalg.norm(a0, axis=-1) * np.linalg.norm(a1, axis=-1)
    ok = np.abs(det) > PARALLEL_TOL * np.maximum(scale, 1e-300)
    det = np.where(ok, det, 1.0)
    u = np.stack([(b0 * a1[..., 1] - b1 * a0[..., 1]) / det, (a0[..., 0] * b1 - a1[..., 0] * b0) / det], -1)
    return u, ok


def residuals(a: np.ndarray, b: np.ndarray, on: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """Worst relative residual max_r (a_r·u − b_r) / (1 + |b_r| + |a_r| |u|_∞) over the rows that are on,
    per candidate: (B, K). The scale is the one `feasible_2d` uses."""
    a0, a1 = a[:, None, :, 0], a[:, None, :, 1]  # explicit 2-D products: much faster than einsum here
    resid = a0 * cand[..., 0:1] + a1 * cand[..., 1:2] - b[:, None, :]
    size = np.abs(cand).max(-1, keepdims=True)
    scale = (1.0 + np.abs(b))[:, None, :] + np.linalg.norm(a, axis=-1)[:, None, :] * size
    resid /= scale
    resid[~np.broadcast_to(on[:, None, :], resid.shape)] = -np.inf
    return resid.max(-1)


def qp_candidates(w: np.ndarray, u_nom: np.ndarray, a: np.ndarray, b: np.ndarray, on: np.ndarray):
    """Every possible optimum of the QP: u_nom, its W-projection onto each row's line, each vertex.
    Returns cand (B, K, 2) and valid (B, K) (rows on, lines not parallel)."""
    bsz, r, _ = a.shape
    winv = np.linalg.inv(w)
    wa = a @ winv.T  # W⁻¹ a_r
    den = (a * wa).sum(-1)
    edge_ok = on & (den > 0)
    step = np.where(edge_ok, ((a * u_nom[:, None]).sum(-1) - b) / np.where(edge_ok, den, 1.0), 0.0)
    edges = u_nom[:, None] - step[..., None] * wa
    ii, jj = np.triu_indices(r, 1)
    verts, vert_ok = _solve2(a[:, ii], a[:, jj], b[:, ii], b[:, jj])
    cand = np.concatenate([u_nom[:, None], edges, verts], 1)
    valid = np.concatenate([np.ones((bsz, 1), bool), edge_ok, vert_ok & on[:, ii] & on[:, jj]], 1)
    return cand, valid


def solve_qp_2d(
    w: np.ndarray,
    u_nom: np.ndarray,
    g: np.ndarray,
    h: np.ndarray,
    on: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    tol: float = 1e-9,
) -> tuple[np.ndarray, np.ndarray]:
    """The hard QP of each item: (u (B, 2), found (B,)); u is NaN where no candidate is feasible.

    The optimum is the feasible candidate of least objective. Candidates feasible to rounding
    (`TIGHT_TOL`) are preferred; where there are none, those feasible to `tol` (the tolerance of the
    feasibility check) are used, so that a QP the check calls feasible always gets an answer.
    """
    a, b, rows_on = all_rows(g, h, on, low, high)
    cand, valid = qp_candidates(w, u_nom, a, b, rows_on)
    res = residuals(a, b, rows_on, cand)
    scale = np.maximum(1.0, np.abs(u_nom).max(-1))[:, None, None]  # same order, no overflow for huge u_nom
    diff = (cand - u_nom[:, None]) / scale
    obj = ((diff @ w) * diff).sum(-1)
    tight, loose = valid & (res <= TIGHT_TOL), valid & (res <= tol)
    use = np.where(tight.any(1, keepdims=True), tight, loose)
    pick = np.where(use, obj, np.inf).argmin(1)
    found = use.any(1)
    u = cand[np.arange(len(pick)), pick]
    return np.where(found[:, None], u, np.nan), found


def min_max_violation_2d(
    g: np.ndarray, h: np.ndarray, on: np.ndarray, low: np.ndarray, high: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """v* = min over the box of max_k (g_k·u − h_k) over the rows that are on, and a minimiser: (B,), (B, 2).

    The LP's optimum is a vertex of {(u, v): u in box, v >= g_k·u − h_k}: a box corner, a point of a
    box edge where two rows are level, or a point where three rows are level. Every candidate is
    clipped into the box (still a valid point, so none undercuts v*). Items with no row on get −inf.
    """
    bsz, p, _ = g.shape
    corners = np.array([[low[0], low[1]], [low[0], high[1]], [high[0], low[1]], [high[0], high[1]]])
    cands = [np.broadcast_to(corners, (bsz, 4, 2))]
    valid = [np.ones((bsz, 4), bool)]
    if p >= 2:
        ii, jj = np.triu_indices(p, 1)
        dg, dh = g[:, ii] - g[:, jj], h[:, ii] - h[:, jj]  # level: dg·u = dh
        pair_on = on[:, ii] & on[:, jj]
        for axis, value in ((0, low[0]), (0, high[0]), (1, low[1]), (1, high[1])):
            free = 1 - axis
            ok = pair_on & (np.abs(dg[..., free]) > PARALLEL_TOL * np.linalg.norm(dg, axis=-1))
            x = (dh - dg[..., axis] * value) / np.where(ok, dg[..., free], 1.0)
            pt = np.empty(x.shape + (2,))
            pt[..., axis], pt[..., free] = value, x
            cands.append(pt)
            valid.append(ok)
    if p >= 3:
        tri = np.array(list(combinations(range(p), 3)))
        k, l, n = tri[:, 0], tri[:, 1], tri[:, 2]
        pt, ok = _solve2(g[:, k] - g[:, l], g[:, k] - g[:, n], h[:, k] - h[:, l], h[:, k] - h[:, n])
        cands.append(pt)
        valid.append(ok & on[:, k] & on[:, l] & on[:, n])
    cand = np.clip(np.concatenate(cands, 1), low, high)
    ok = np.concatenate(valid, 1)
    viol = cand[..., 0:1] * g[:, None, :, 0] + cand[..., 1:2] * g[:, None, :, 1] - h[:, None, :]
    viol = np.where(on[:, None, :], viol, -np.inf).max(-1)
    viol = np.where(ok, viol, np.inf)
    best = viol.argmin(1)
    idx = np.arange(bsz)
    return np.where(on.any(1), viol[idx, best], -np.inf), cand[idx, best]


def solve_relaxed_2d(
    w: np.ndarray,
    u_nom: np.ndarray,
    g: np.ndarray,
    h: np.ndarray,
    on: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    tol: float = 1e-9,
) -> tuple[np.ndarray, np.ndarray]:
    """The lexicographic relaxation: least worst violation v* first, then nearest to u_nom.

    Returns (u (B, 2), v* (B,)). Where the second stage finds no candidate (rounding at a single
    point), the first stage's minimiser is returned: it has the same worst violation.
    """
    v, u_v = min_max_violation_2d(g, h, on, low, high)
    shift = np.maximum(v, 0.0)
    u, found = solve_qp_2d(w, u_nom, g, h + shift[:, None], on, low, high, tol)
    return np.where(found[:, None], u, u_v), v
