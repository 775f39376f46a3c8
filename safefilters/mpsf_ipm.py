"""A batched dense primal-dual interior-point method for small convex QPs (Mehrotra predictor-corrector).

    min ½ zᵀ diag(p) z + qᵀ z   s.t.   G z >= b,

for a whole batch at once: every iteration is a handful of batched matrix products and one batched Cholesky
solve of the (n, n) normal equations, so a thousand 20-variable plans cost about what one does in Python.
Each item converges on its own (its own step lengths); the answer meets its rows to rounding once the
residuals are below `tol`, which is what the predictive filter needs (exact passthrough, no tolerance-sized
violations), and which an ADMM solver's 1e-4..1e-6 residuals did not give it (`safefilters.mpsf`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = ["solve_qps"]


def _step_length(v: np.ndarray, dv: np.ndarray) -> np.ndarray:
    """The largest α in (0, 1] with v + α dv >= 0, per item (v > 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(dv < 0, -v / dv, np.inf)
    return np.minimum(1.0, ratio.min(axis=1))


def _mv(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Batched matrix-vector product (B, r, c) @ (B, c) -> (B, r)."""
    return (a @ v[..., None])[..., 0]


def _solve(m: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x with m x = rhs per item (B, n), and which items could be solved (a singular one gets x = 0)."""
    ok = np.isfinite(m).all(axis=(1, 2)) & np.isfinite(rhs).all(axis=1)
    m = np.where(ok[:, None, None], m, np.eye(m.shape[1]))
    rhs = np.where(ok[:, None], rhs, 0.0)
    try:
        return np.linalg.solve(m, rhs[..., None])[..., 0], ok
    except np.linalg.LinAlgError:
        x = np.zeros_like(rhs)
        for i in range(len(m)):  # only when some item is singular: find which
            try:
                x[i] = np.linalg.solve(m[i], rhs[i])
            except np.linalg.LinAlgError:
                ok[i] = False
        return x, ok


@dataclass
class _Items:
    """The items still iterating: their data (rows g (B, R, n) with dropped rows zeroed, right-hand sides bb of
    rows then bounds, which entries are live), tolerances and iterates (z, slacks s, multipliers λ)."""

    work: np.ndarray  # (B,) index of each item in the batch
    g: np.ndarray
    gt: np.ndarray
    bb: np.ndarray
    q: np.ndarray
    live: np.ndarray
    count: np.ndarray
    tol_p: np.ndarray
    tol_d: np.ndarray
    z: np.ndarray
    s: np.ndarray
    lam: np.ndarray

    def rows_of(self, z: np.ndarray) -> np.ndarray:
        """(G z, z, −z) of the items."""
        return np.concatenate([_mv(self.g, z), z, -z], axis=1)

    def transposed(self, v: np.ndarray) -> np.ndarray:
        """Gᵀ v_rows + v_low − v_high of the items."""
        rows, n = self.g.shape[1:]
        return _mv(self.gt, v[:, :rows]) + v[:, rows : rows + n] - v[:, rows + n :]

    def subset(self, keep: np.ndarray) -> _Items:
        """The items where keep is True."""
        return _Items(*(getattr(self, f.name)[keep] for f in fields(self)))


def _start(q, g, b, low, high, tol: float) -> _Items:
    """The items' data with the bounds as extra rows, z at the box clip of 0, slacks >= 1 and λ = 1."""
    batch, rows, n = g.shape
    live = np.concatenate([np.isfinite(b), np.ones((batch, 2 * n), bool)], axis=1)
    g = np.where(live[:, :rows, None], g, 0.0)
    bb = np.concatenate(
        [np.where(live[:, :rows], b, -1.0), np.broadcast_to(np.concatenate([low, -high]), (batch, 2 * n))], 1
    )
    tol_p = tol * (1.0 + np.abs(bb).max(axis=1))
    tol_d = tol * (1.0 + np.abs(q).max(axis=1))
    z = np.clip(np.zeros((batch, n)), low, high)
    items = _Items(np.arange(batch), g, g.transpose(0, 2, 1), bb, q, live, live.sum(axis=1), tol_p, tol_d, z, z, z)
    items.s = np.maximum(items.rows_of(z) - bb, 1.0)
    items.lam = np.ones_like(items.s)
    return items


def _residuals(it: _Items, p_diag) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dual residual r_d (B, n), primal residual r_p (B, R + 2n) and mean complementarity μ (B,)."""
    r_d = p_diag * it.z + it.q - it.transposed(it.lam * it.live)
    r_p = (it.rows_of(it.z) - it.s - it.bb) * it.live
    mu = (it.s * it.lam * it.live).sum(axis=1) / it.count
    return r_d, r_p, mu


def _normal_matrix(it: _Items, p_diag) -> tuple[np.ndarray, np.ndarray]:
    """The Jacobi-scaled normal matrix (B, n, n) of the Newton system (unit diagonal: the solve keeps its
    accuracy) and its scaling (B, n)."""
    rows, n = it.g.shape[1:]
    d = np.minimum(np.where(it.live, it.lam / it.s, 0.0), 1e20)
    m = it.gt @ (d[:, :rows, None] * it.g)
    diag = p_diag + d[:, rows : rows + n] + d[:, rows + n :]
    m[:, np.arange(n), np.arange(n)] += diag + 1e-12
    with np.errstate(all="ignore"):
        jacobi = 1.0 / np.sqrt(m[:, np.arange(n), np.arange(n)])
    return jacobi[:, :, None] * m * jacobi[:, None, :], jacobi


def _direction(it: _Items, scaled: tuple[np.ndarray, np.ndarray], r_d, r_p, rc):
    """The Newton step (dz, ds, dλ) for the complementarity right-hand side rc, and which items had one."""
    m, jacobi = scaled
    live, lam, s = it.live, it.lam, it.s
    rhs = -r_d + it.transposed(np.where(live, (rc - lam * r_p) / s, 0.0))
    dz, solved = _solve(m, jacobi * rhs)
    dz = jacobi * dz
    ds = np.where(live, it.rows_of(dz) + r_p, 0.0)  # a dropped row's slack stays put (never blocks a step)
    return dz, ds, np.where(live, (rc - lam * ds) / s, 0.0), solved


def _step(it: _Items, p_diag, r_d, r_p, mu) -> None:
    """One Mehrotra predictor-corrector step of every item, in place."""
    scaled = _normal_matrix(it, p_diag)
    s, lam = it.s, it.lam
    dz, ds, dl, invertible = _direction(it, scaled, r_d, r_p, -s * lam)  # affine (predictor) step
    a = np.minimum(_step_length(s, ds), _step_length(lam, dl))[:, None]
    mu_aff = ((s + a * ds) * (lam + a * dl) * it.live).sum(axis=1) / it.count
    sigma = (mu_aff / np.maximum(mu, 1e-300)) ** 3
    dz, ds, dl, solved = _direction(it, scaled, r_d, r_p, -s * lam - ds * dl + (sigma * mu)[:, None])  # corrector
    invertible &= solved
    a = 0.99 * np.minimum(_step_length(s, ds), _step_length(lam, dl))
    a = np.where(np.isfinite(a) & invertible, a, 0.0)[:, None]
    with np.errstate(invalid="ignore"):
        it.z = it.z + a * np.nan_to_num(dz)
        it.s = np.maximum(s + a * np.nan_to_num(ds), 1e-300)
        it.lam = np.maximum(lam + a * np.nan_to_num(dl), 1e-300)


def solve_qps(p_diag, q, g, b, low, high, iterations: int = 40, tol: float = 1e-9):
    """z (B, n), converged (B,) bool, iterations run.

    min ½ zᵀ diag(p) z + qᵀ z s.t. G z >= b and low <= z <= high: p_diag (n,) >= 0, q (B, n), g (B, R, n),
    b (B, R), low and high (n,) finite. The bounds are kept apart from the rows (their part of the normal matrix
    is diagonal), which halves the work when there are as many bounds as rows. Rows with b = −inf are dropped.
    Converged: primal residual <= tol (1 + max |b|), dual residual and mean complementarity <= tol (1 + max |q|).
    """
    items = _start(q, g, b, low, high, tol)
    z_out, converged = items.z.copy(), np.zeros(g.shape[0], bool)
    it = 0
    for it in range(1, iterations + 1):  # noqa: B007 (the count is returned)
        r_d, r_p, mu = _residuals(items, p_diag)
        done = (np.abs(r_d).max(axis=1) <= items.tol_d) & (np.abs(r_p).max(axis=1) <= items.tol_p)
        done &= mu <= items.tol_d
        if done.any():  # converged items leave the working set
            z_out[items.work[done]], converged[items.work[done]] = items.z[done], True
            keep = ~done
            items, r_d, r_p, mu = items.subset(keep), r_d[keep], r_p[keep], mu[keep]
            if items.work.size == 0:
                break
        _step(items, p_diag, r_d, r_p, mu)
    z_out[items.work] = items.z
    return z_out, converged, it
