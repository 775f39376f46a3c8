"""OSQP back end of `safefilters.qp`: batches of small box-and-half-plane QPs, set up once, then updated.

Two layouts of the same problems: `BlockQP` stacks N items in one block-diagonal OSQP problem,
`PerItemQP` keeps one small problem per item. Both take the rows already normalised (hard rows:
a relaxation moves them first). Nothing here knows where the rows come from, and nothing is tied to m = 2.
"""

from __future__ import annotations

import numpy as np
import osqp
import scipy.sparse as sp

OSQP_SOLVED = 1  # osqp status values (osqp.SolverStatus): solved
OSQP_SOLVED_INACCURATE = 2


def osqp_options(config, **extra) -> dict:
    """OSQP settings from a config's eps_abs, eps_rel, max_iter and polish: quiet, warm-started, tight
    infeasibility tolerances, rho adapted every 25 iterations (OSQP's 50 stalls on some items); `extra` adds
    or overrides settings."""
    return (
        dict(
            verbose=False,
            eps_abs=config.eps_abs,
            eps_rel=config.eps_rel,
            max_iter=int(config.max_iter),
            polishing=bool(config.polish),
            warm_starting=True,
            eps_prim_inf=1e-9,
            eps_dual_inf=1e-9,
            adaptive_rho_interval=25,
        )
        | extra
    )


def _osqp_solve(solver) -> tuple[np.ndarray | None, int, int]:
    """Solve; return (x, status value, iterations). Reads OSQP 1.x's extension object directly when
    it is there: the public `solve()` copies every info field into a new namespace on each call,
    which costs more than solving one of these QPs."""
    ext = getattr(solver, "_solver", None)
    if ext is not None and hasattr(ext, "solve") and hasattr(ext, "info") and hasattr(ext, "solution"):
        ext.solve()
        info = ext.info
        return ext.solution.x, int(info.status_val), int(info.iter)
    res = solver.solve(raise_error=False)
    return res.x, int(res.info.status_val), int(res.info.iter)


class BlockQP:
    """N stacked per-item QPs in one block-diagonal OSQP problem of fixed sparsity.

    Variables per item: u (m). Rows per item: P half-plane rows g·u <= h (inactive: upper = ∞), then
    m box rows. Only the g entries of A, q and u change between steps; the problem is updated and
    warm-started, never rebuilt.
    """

    def __init__(self, nitems: int, rows: int, w: np.ndarray, low: np.ndarray, high: np.ndarray, settings: dict):
        m, p = w.shape[0], rows
        self.n_items, self.m, self.p = nitems, m, p
        nr = p + m
        self.nr = nr
        pb = sp.triu(sp.csc_matrix(w), format="csc")  # upper triangle of W
        # A block: a dense pattern for g (explicit entries, so Ax has a fixed layout), then the box
        rows_, cols, vals = [], [], []
        for j in range(m):
            for k in range(p):
                rows_.append(k)  # g placeholders
                cols.append(j)
                vals.append(1.0)
            rows_.append(p + j)  # box
            cols.append(j)
            vals.append(1.0)
        ab = sp.csc_matrix((vals, (rows_, cols)), shape=(nr, m))
        ab.sort_indices()
        # positions of g_{k, j} inside one block's data: column j holds rows 0..p-1 then the box row
        g_pos = np.array([[ab.indptr[j] + k for j in range(m)] for k in range(p)])  # (p, m)
        self.P = sp.block_diag([pb] * nitems, format="csc")
        self.A = sp.block_diag([ab] * nitems, format="csc")
        self.A.sort_indices()
        self._ax = np.tile(ab.data, nitems)
        self._ax_idx = (np.arange(nitems)[:, None, None] * ab.nnz + g_pos[None]).reshape(nitems, p, m)
        self.q = np.zeros(nitems * m)
        self.l = np.tile(np.concatenate([np.full(p, -np.inf), low]), nitems)
        self.u = np.tile(np.concatenate([np.full(p, np.inf), high]), nitems)
        self.high = high
        self.solver = osqp.OSQP()
        self.solver.setup(self.P, self.q, self.A, self.l, self.u, **settings)
        self.w = w

    def solve(self, use: np.ndarray, g: np.ndarray, h: np.ndarray, active: np.ndarray, u_nom: np.ndarray):
        """Solve for the items in `use` (bool (N,)); others get a trivial problem. Returns u, status, iterations."""
        n, m, p, nr = self.n_items, self.m, self.p, self.nr
        self._ax[self._ax_idx] = np.where((use[:, None] & active)[..., None], g, 0.0)
        q = np.zeros((n, m))
        q[use] = -u_nom[use] @ self.w
        up = np.empty((n, nr))
        up[:, :p] = np.where(use[:, None] & active, h, np.inf)
        up[:, p:] = self.high
        self.solver.update(q=q.ravel(), u=up.ravel(), Ax=self._ax)
        x, status_val, iters = _osqp_solve(self.solver)
        x = np.full(n * m, np.nan) if x is None else np.array(x, dtype=float)  # a copy, not a view
        return x.reshape(n, m), np.full(n, status_val), np.full(n, iters)


class PerItemQP:
    """One small OSQP problem per item (each one block of `BlockQP`), set up on first use."""

    def __init__(self, nitems: int, rows: int, w: np.ndarray, low: np.ndarray, high: np.ndarray, settings: dict):
        self.args = (rows, w, low, high, settings)
        self.items: list[BlockQP | None] = [None] * nitems
        self.m = w.shape[0]

    def solve(self, use, g, h, active, u_nom):
        n, m = len(self.items), self.m
        uu = np.full((n, m), np.nan)
        status, iters = np.zeros(n, int), np.zeros(n, int)
        one = np.ones(1, bool)
        for i in np.flatnonzero(use):  # one OSQP call per item: the loop is the layout's point
            qp = self.items[i]
            if qp is None:
                qp = self.items[i] = BlockQP(1, *self.args)
            sl = slice(i, i + 1)
            a, st, it = qp.solve(one, g[sl], h[sl], active[sl], u_nom[sl])
            uu[i], status[i], iters[i] = a[0], st[0], it[0]
        return uu, status, iters
