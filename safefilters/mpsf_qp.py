"""The OSQP problem of the predictive safety filter: a batch of condensed plan QPs in one block-diagonal problem.

Per item the variables are z = (ũ (m N), s): the box-normalised plan (u = centre + half ⊙ ũ) and one slack
s >= 0 shared by every state row. Rows per item:

    G_n ũ + s >= b        (R state and terminal rows, linearised, each scaled to a unit-norm gradient),
    -1 <= ũ <= 1           (the action box),   s >= 0,

with cost ½ zᵀ P z + qᵀ z: the weighted distance of u_0 from the nominal, a small regularisation of the rest of
the plan toward the reference, and `slack_penalty` · s. Each run starts from the reference plan and the last
run's duals shifted by a period. The slack keeps every item's QP feasible, so one infeasible item cannot spoil
the batch's shared ADMM run; an item whose slack is not zero has no feasible plan. The sparsity pattern (the rows'
Jacobian pattern, known symbolically) is fixed: the problem is set up once per batch size and then only updated
(q, lower bounds, and for a nonlinear model the Jacobian entries) and warm-started.
"""

from __future__ import annotations

import numpy as np
import osqp
import scipy.sparse as sp

from .qp_osqp import OSQP_SOLVED, OSQP_SOLVED_INACCURATE, _osqp_solve

__all__ = ["CondensedBlockQP"]

OSQP_INF = np.inf


class CondensedBlockQP:
    """`items` condensed plan QPs with `rows` state rows over `nvar` = m N plan variables, one OSQP problem.

    `pattern` = (row, col) indices of the Jacobian's structural non-zeros in the order their values come in;
    `values` ((nz,) or (items, nz)) the entries it is set up with; `p_diag` (nvar,) the cost's diagonal on δũ
    (u_0's weight first, then the regularisation).
    """

    def __init__(self, items: int, rows: int, pattern, values, p_diag: np.ndarray, slack_penalty: float, settings):
        nvar = p_diag.size
        self.items, self.rows, self.nvar = items, rows, nvar
        jr, jc = (np.asarray(a, dtype=int) for a in pattern)
        nz = jr.size
        # one item's A: state rows (Jacobian entries, then the slack column), box rows, the slack row
        r = np.concatenate([jr, np.arange(rows), rows + np.arange(nvar), [rows + nvar]])
        c = np.concatenate([jc, np.full(rows, nvar), np.arange(nvar), [nvar]])
        label = np.arange(1, r.size + 1, dtype=float)  # CSC order of the entries, read back from their labels
        block = sp.csc_matrix((label, (r, c)), shape=(rows + nvar + 1, nvar + 1))
        block.sort_indices()
        self._order = block.data.astype(int) - 1
        self._item_data = np.ones((items, r.size))
        self._item_data[:, :nz] = values  # the matrix it is set up with (a linear model's, for good)
        self._nz = nz
        self.A = sp.block_diag([block] * items, format="csc")
        self.A.sort_indices()
        p_block = sp.diags(np.concatenate([p_diag, [0.0]]), format="csc")
        self.P = sp.block_diag([p_block] * items, format="csc")
        self.q = np.zeros((items, nvar + 1))
        self.q[:, nvar] = slack_penalty
        self._p_diag = p_diag
        self.lower = np.zeros((items, rows + nvar + 1))
        self.upper = np.full((items, rows + nvar + 1), OSQP_INF)
        self.upper[:, rows : rows + nvar] = 1.0
        self.lower[:, rows : rows + nvar] = -1.0
        self._y: np.ndarray | None = None
        self.solver = osqp.OSQP()
        self.solver.setup(
            self.P, self.q.ravel(), self._a_data_matrix(), self.lower.ravel(), self.upper.ravel(), **settings
        )

    def _a_data_matrix(self) -> sp.csc_matrix:
        a = self.A.copy()
        a.data = self._item_data[:, self._order].ravel()
        return a

    def solve(self, values, bounds, target, warm_x, dual_order, update_matrix: bool):
        """One ADMM run for every item.

        values (B, nz): the row-normalised Jacobian entries; bounds (B, R): b; target (B, nvar): the plan each
        variable's quadratic cost pulls toward (box-normalised); warm_x (B, nvar): the plan to start from;
        dual_order (R + nvar + 1,): each row's dual is started from the last solve's dual of row `dual_order[i]`
        (the plan shifted by a period). Returns (z (B, nvar + 1) or NaN, OSQP status value, iterations).
        """
        rows, nvar = self.rows, self.nvar
        kw = {}
        if update_matrix:
            self._item_data[:, : self._nz] = values
            kw["Ax"] = self._item_data[:, self._order].ravel()
        self.q[:, :nvar] = -self._p_diag * target
        self.lower[:, :rows] = bounds
        self.solver.update(q=self.q.ravel(), l=self.lower.ravel(), **kw)
        x0 = np.concatenate([warm_x, np.zeros((self.items, 1))], axis=1)
        y0 = self._y[:, dual_order] if self._y is not None else np.zeros((self.items, rows + nvar + 1))
        self.solver.warm_start(x=x0.ravel(), y=y0.ravel())
        z, status, iters = _osqp_solve(self.solver)
        ext = getattr(self.solver, "_solver", None)
        y = ext.solution.y if ext is not None and hasattr(ext, "solution") else None
        if y is not None and np.all(np.isfinite(y)) and self.converged(status):
            self._y = np.array(y, dtype=float).reshape(self.items, -1)
        z = np.full(self.items * (nvar + 1), np.nan) if z is None else np.array(z, dtype=float)
        return z.reshape(self.items, nvar + 1), status, iters

    @staticmethod
    def converged(status: int) -> bool:
        return status in (OSQP_SOLVED, OSQP_SOLVED_INACCURATE)
