"""A batched dense primal-dual interior-point method for small convex QPs (Mehrotra predictor-corrector).

    min ½ zᵀ diag(p) z + qᵀ z   s.t.   G z >= b,

for a whole batch at once: every iteration is a handful of batched matrix products and one batched Cholesky
solve of the (n, n) normal equations, so a thousand 20-variable plans cost about what one does in Python.
Each item converges on its own (its own step lengths); the answer meets its rows to rounding once the
residuals are below `tol`, which is what the predictive filter needs (exact passthrough, no tolerance-sized
violations), and which an ADMM solver's 1e-4..1e-6 residuals did not give it (`safefilters.mpsf`).
"""

from __future__ import annotations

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


def solve_qps(p_diag, q, g, b, low, high, iterations: int = 40, tol: float = 1e-9):
    """z (B, n), converged (B,) bool, iterations run.

    min ½ zᵀ diag(p) z + qᵀ z s.t. G z >= b and low <= z <= high: p_diag (n,) >= 0, q (B, n), g (B, R, n),
    b (B, R), low and high (n,) finite. The bounds are kept apart from the rows (their part of the normal matrix
    is diagonal), which halves the work when there are as many bounds as rows. Rows with b = −inf are dropped.
    Converged: primal residual <= tol (1 + max |b|), dual residual and mean complementarity <= tol (1 + max |q|).
    """
    batch, rows, n = g.shape
    live = np.concatenate([np.isfinite(b), np.ones((batch, 2 * n), bool)], axis=1)
    count = live.sum(axis=1)
    g = np.where(live[:, :rows, None], g, 0.0)
    bb = np.concatenate(
        [np.where(live[:, :rows], b, -1.0), np.broadcast_to(np.concatenate([low, -high]), (batch, 2 * n))], 1
    )
    gt = g.transpose(0, 2, 1)

    def rows_of(z):  # (G z, z, −z) of the working items
        return np.concatenate([_mv(g, z), z, -z], axis=1)

    def transposed(v):  # Gᵀ v_rows + v_low − v_high of the working items
        return _mv(gt, v[:, :rows]) + v[:, rows : rows + n] - v[:, rows + n :]

    z = np.clip(np.zeros((batch, n)), low, high)
    s = np.maximum(rows_of(z) - bb, 1.0)
    lam = np.ones_like(s)
    tol_p = tol * (1.0 + np.abs(bb).max(axis=1))
    tol_d = tol * (1.0 + np.abs(q).max(axis=1))
    z_out, converged, work = z.copy(), np.zeros(batch, bool), np.arange(batch)
    it = 0
    for it in range(1, iterations + 1):  # noqa: B007 (the count is returned)
        r_d = p_diag * z + q - transposed(lam * live)
        r_p = (rows_of(z) - s - bb) * live
        mu = (s * lam * live).sum(axis=1) / count
        done = (np.abs(r_d).max(axis=1) <= tol_d) & (np.abs(r_p).max(axis=1) <= tol_p) & (mu <= tol_d)
        if done.any():  # converged items leave the working set
            z_out[work[done]], converged[work[done]] = z[done], True
            keep = ~done
            work, z, s, lam, r_d, r_p, mu = work[keep], z[keep], s[keep], lam[keep], r_d[keep], r_p[keep], mu[keep]
            g, gt, bb, q, live, count = g[keep], gt[keep], bb[keep], q[keep], live[keep], count[keep]
            tol_p, tol_d = tol_p[keep], tol_d[keep]
            if work.size == 0:
                break
        d = np.minimum(np.where(live, lam / s, 0.0), 1e20)
        m = gt @ (d[:, :rows, None] * g)
        diag = p_diag + d[:, rows : rows + n] + d[:, rows + n :]
        m[:, np.arange(n), np.arange(n)] += diag + 1e-12
        with np.errstate(all="ignore"):
            jacobi = 1.0 / np.sqrt(m[:, np.arange(n), np.arange(n)])  # unit diagonal: the solve keeps its accuracy
        m = jacobi[:, :, None] * m * jacobi[:, None, :]

        def direction(rc, m=m, jacobi=jacobi, r_d=r_d, r_p=r_p, live=live, lam=lam, s=s):
            """The Newton step (dz, ds, dλ) for the complementarity right-hand side rc, and which items had one."""
            rhs = -r_d + transposed(np.where(live, (rc - lam * r_p) / s, 0.0))
            dz, solved = _solve(m, jacobi * rhs)
            dz = jacobi * dz
            ds = np.where(live, rows_of(dz) + r_p, 0.0)  # a dropped row's slack stays put (never blocks a step)
            return dz, ds, np.where(live, (rc - lam * ds) / s, 0.0), solved

        dz, ds, dl, invertible = direction(-s * lam)  # affine (predictor) step
        a = np.minimum(_step_length(s, ds), _step_length(lam, dl))[:, None]
        mu_aff = ((s + a * ds) * (lam + a * dl) * live).sum(axis=1) / count
        sigma = (mu_aff / np.maximum(mu, 1e-300)) ** 3
        dz, ds, dl, solved = direction(-s * lam - ds * dl + (sigma * mu)[:, None])  # corrector
        invertible &= solved
        a = 0.99 * np.minimum(_step_length(s, ds), _step_length(lam, dl))
        a = np.where(np.isfinite(a) & invertible, a, 0.0)[:, None]
        with np.errstate(invalid="ignore"):
            z = z + a * np.nan_to_num(dz)
            s = np.maximum(s + a * np.nan_to_num(ds), 1e-300)
            lam = np.maximum(lam + a * np.nan_to_num(dl), 1e-300)
    z_out[work] = z
    return z_out, converged, it
