"""A predictive safety filter (model predictive safety certification, Wabersich and Zeilinger) for any model.

Over a horizon of N control periods (zero-order hold) it plans actions u_0 .. u_{N-1} that minimise
‖u_0 − u_nom‖²_W (plus a small regularisation of the rest of the plan's change), subject to the discrete
dynamics, the action box, the model's state constraints h_j(x_k) >= margin at every predicted stage k = 1..N,
and its terminal set c(x_N) >= 0; it applies u_0 and keeps the plan.

The QP is condensed (single shooting): the plan is the only variable and the predicted rows are functions of it,
`H(x_0, ũ, p)`, with ũ the box-normalised plan and p the model's parameters (e.g. a measured obstacle's state).
CasADi gives, stage by stage, x_{k+1}, its exact Jacobians and the rows, each stage one mapped call for the whole
batch (the Jacobian of H is condensed from them in numpy), so each step is:

- a real-time iteration (one SQP step): linearise H around the reference plan, the previous plan shifted by one
  period (its last action held), and solve that QP for the whole batch at once with a dense interior-point method
  (`safefilters.mpsf_ipm`, the default) or OSQP (one block-diagonal problem, `solver="osqp"`,
  `safefilters.mpsf_qp`). For a model whose rows are affine in the plan (a linear system with affine constraints,
  e.g. the double integrator) the Jacobian is constant and the QP exact: one solve is the filter's exact answer.
  The interior point meets the rows to about 1e-10; OSQP's ADMM, measured on the double integrator's braking rows,
  needed hundreds to thousands of iterations for 1e-6 and then left tolerance-sized violations and fallbacks, so
  it is kept only as the alternative back end.
- per item, the plan is accepted when the solver converged for it and its slack and row violations are below
  `feasibility_tol` (a shared slack variable, an exact penalty, keeps each item's QP feasible, so an infeasible
  item shows as a non-zero slack and cannot spoil the batch's solve).
- otherwise the next action of the last accepted plan is applied (`STATUS_FALLBACK`, `fallback_used`), and once
  that plan is used up, or when there never was one, the model's documented emergency action
  (`STATUS_FAILED`). The nominal is never applied silently.

Safety value: the plan's smallest predicted `h_j(x_k) − margin` over stages 1..N (>= 0: the plan keeps every
state constraint with the margin; for a nonlinear model the linearised prediction); for a fallback item the value
its plan had, and NaN for an emergency action (no plan vouches for it).

`IpoptPredictiveFilter` solves the same condensed problem to convergence with IPOPT through CasADi's nlpsol, one
item at a time: the reference the benchmark and the tests compare against.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .casadi_map import MappedFunction
from .interface import (
    STATUS_CLIPPED,
    STATUS_FAILED,
    STATUS_FALLBACK,
    STATUS_PASSTHROUGH,
    STATUS_SOLVED,
    FilterReport,
    check_batch,
    check_number,
    clip_to_box,
)
from .mpsf_ipm import solve_qps
from .mpsf_qp import CondensedBlockQP

__all__ = ["DATA_LIMIT", "IpoptPredictiveFilter", "MPSFConfig", "PredictiveModel", "PredictiveSafetyFilter"]

# QP data beyond this magnitude (a state far outside any model's range, e.g. speeds of 1e200) is not given to
# OSQP, whose infinity is 1e30: such an item counts as a failed solve
DATA_LIMIT = 1e12
Builder = Callable[[str, list, list], ca.Function]  # (name, inputs, outputs) -> Function, e.g. compiled to C


@dataclass(frozen=True)
class MPSFConfig:
    """Settings of the predictive safety filter; the defaults are the double integrator's (N = 10)."""

    horizon: int = 10  # N: predicted control periods
    margin: float = 0.0  # every predicted stage keeps h_j(x_k) >= margin (units of the model's barrier)
    weights: tuple[float, ...] | None = None  # diagonal of W in ‖u_0 − u_nom‖²_W (physical units); None: identity
    regularization: float = 1e-6  # weight of the change of u_1..u_{N-1} from the reference, relative to W
    slack_penalty: float = 1e3  # cost per unit of the shared slack (rows are unit-normalised in the plan space and
    # the plan's cost is O(1) per unit of box-normalised action: far above its multipliers, an exact penalty)
    feasibility_tol: float = 1e-6  # a plan whose slack or row violation exceeds this (normalised) is not accepted
    passthrough_tol: float = 1e-8  # a plan u_0 within this (box-normalised) of the nominal applies the nominal
    eps_abs: float = 1e-6  # OSQP tolerances
    eps_rel: float = 1e-6
    solver: str = "ipm"  # "ipm": batched dense interior point (safefilters.mpsf_ipm); "osqp": one block OSQP problem
    tolerance: float = 1e-9  # interior point: residuals relative to the data (safefilters.mpsf_ipm.solve_qps)
    max_iter: int = 40  # iteration cap (interior point; OSQP: ADMM iterations); an item not converged by then fails
    polish: bool = False  # OSQP polishing (one active-set solve of the whole block)

    def __post_init__(self):
        if not isinstance(self.horizon, (int, np.integer)) or isinstance(self.horizon, bool) or self.horizon < 1:
            raise ValueError(f"MPSFConfig.horizon must be a positive integer, got {self.horizon!r}")
        if not isinstance(self.max_iter, (int, np.integer)) or isinstance(self.max_iter, bool) or self.max_iter < 1:
            raise ValueError(f"MPSFConfig.max_iter must be a positive integer, got {self.max_iter!r}")
        if self.solver not in ("ipm", "osqp"):
            raise ValueError(f"MPSFConfig.solver must be 'ipm' or 'osqp', got {self.solver!r}")
        check_number("MPSFConfig.margin", self.margin)
        check_number("MPSFConfig.regularization", self.regularization, 0.0)
        check_number("MPSFConfig.slack_penalty", self.slack_penalty, 0.0, strict_low=True)
        for name in ("feasibility_tol", "passthrough_tol", "tolerance", "eps_abs", "eps_rel"):
            check_number(f"MPSFConfig.{name}", getattr(self, name), 0.0, strict_low=True)
        if self.weights is not None:
            for i, w in enumerate(self.weights):
                check_number(f"MPSFConfig.weights[{i}]", w, 0.0, strict_low=True)


@dataclass(frozen=True)
class PredictiveModel:
    """What the filter predicts with: a discrete model, its constraints, its box and its emergency action.

    `step` (x (n), u (m)) -> x⁺: one control period of `dt` s under zero-order hold. `barrier` (x, p, t) -> h (J):
    the state constraints h >= margin at predicted time t (s after now). `terminal` (x, p, t) -> c (T): the terminal
    set c >= 0 at the last stage. `emergency` ((B, n) states, (B, n_p) parameters) -> (B, m): the action used when no
    plan is left (clipped into the box). The filter's input state gives x from `state_columns` (None: all of it)
    and p from `param_columns` (e.g. a measured obstacle's state).
    """

    step: ca.Function
    barrier: ca.Function
    terminal: ca.Function
    low: np.ndarray
    high: np.ndarray
    emergency: Callable[[np.ndarray, np.ndarray], np.ndarray]
    dt: float
    state_columns: tuple[int, ...] | None = None
    param_columns: tuple[int, ...] = ()
    name: str = "model"

    def __post_init__(self):
        check_number(f"{self.name}: dt", self.dt, 0.0, strict_low=True)
        low, high = np.asarray(self.low, dtype=float), np.asarray(self.high, dtype=float)
        m = self.step.size1_in(1)
        if low.shape != (m,) or high.shape != (m,) or not np.all(np.isfinite(low) & np.isfinite(high)):
            raise ValueError(f"{self.name}: the action box must be two finite ({m},) vectors, got {low}, {high}")
        if np.any(low >= high):
            raise ValueError(f"{self.name}: the action box needs low < high in every entry, got {low}, {high}")
        n, n_p = self.step.size1_in(0), len(self.param_columns)
        for f in (self.barrier, self.terminal):
            if f.n_in() != 3 or (f.size1_in(0), f.size1_in(1), f.size1_in(2)) != (n, n_p, 1):
                raise ValueError(f"{self.name}: {f.name()} must take (x ({n}), p ({n_p}), t (1))")

    @property
    def state_dim(self) -> int:
        return int(self.step.size1_in(0))

    @property
    def action_dim(self) -> int:
        return int(self.step.size1_in(1))

    def split(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x (B, n), p (B, n_p)) from the filter's input state."""
        x = state if self.state_columns is None else state[:, list(self.state_columns)]
        if x.shape[1] != self.state_dim:
            raise ValueError(f"{self.name}: the state gives {x.shape[1]} model states, the model has {self.state_dim}")
        return x, state[:, list(self.param_columns)]


def condensed_rows(model: PredictiveModel, horizon: int) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, int]:
    """(x0, ũ, p, H, stage rows): the predicted rows H (stage rows h(x_k), k = 1..N, then the terminal rows) as
    SX of the initial state, the box-normalised plan ũ (m N, u_k = ũ[k m : (k + 1) m]) and the parameters."""
    n, m = model.state_dim, model.action_dim
    x0, z, p = ca.SX.sym("x0", n), ca.SX.sym("u", m * horizon), ca.SX.sym("p", len(model.param_columns))
    centre, half = (model.low + model.high) / 2, (model.high - model.low) / 2
    x, rows = x0, []
    for k in range(horizon):
        x = model.step(x, ca.DM(centre) + ca.DM(half) * z[k * m : (k + 1) * m])
        rows.append(model.barrier(x, p, (k + 1) * model.dt))
    stage_rows = sum(r.shape[0] for r in rows)
    rows.append(model.terminal(x, p, horizon * model.dt))
    return x0, z, p, ca.vertcat(*rows), stage_rows


class _Condensed:
    """H and the entries of dH/dũ for a batch: the plan rolled out stage by stage, each stage one mapped CasADi call
    giving x_{k+1}, its Jacobians A_k, B_k and the rows with their state gradient; the sensitivities
    S_{k+1} = A_k S_k + [B_k at u_k] are condensed in numpy (cheaper than CasADi's Jacobian of the whole rollout)."""

    def __init__(self, model: PredictiveModel, horizon: int, build: Builder | None):
        n, m = model.state_dim, model.action_dim
        x, v, p, t = ca.SX.sym("x", n), ca.SX.sym("v", m), ca.SX.sym("p", len(model.param_columns)), ca.SX.sym("t")
        centre, half = (model.low + model.high) / 2, (model.high - model.low) / 2
        nxt = model.step(x, ca.DM(centre) + ca.DM(half) * v)
        hx, c = model.barrier(x, p, t), model.terminal(x, p, t)
        jacs = [ca.jacobian(nxt, x), ca.jacobian(nxt, v), ca.jacobian(hx, x), ca.jacobian(c, x)]
        self.linear = not any(ca.depends_on(j, ca.vertcat(x, v, p, t)) for j in jacs)
        h, dh = ca.Function("rows_at", [x, p, t], [hx, jacs[2]])(nxt, p, t)  # the rows at x_{k+1}
        jacs[2] = dh
        make = build or (lambda name, i, o: ca.Function(name, i, o))
        stage = ca.vertcat(nxt, ca.vec(jacs[0]), ca.vec(jacs[1]), h, ca.vec(jacs[2]))
        self._stage = MappedFunction(make("mpsf_stage", [x, v, p, t], [ca.densify(ca.cse(stage))]))
        self._terminal = MappedFunction(
            make("mpsf_terminal", [x, p, t], [ca.densify(ca.cse(ca.vertcat(c, ca.vec(jacs[3]))))])
        )
        self.n, self.m, self.horizon, self.dt = n, m, horizon, model.dt
        self.per_stage, self.terminal_rows = int(h.shape[0]), int(c.shape[0])
        self.stage_rows = self.per_stage * horizon
        self.rows = self.stage_rows + self.terminal_rows
        # the rows of stage k (state x_{k+1}) depend on u_0..u_k only; the terminal rows on the whole plan
        reach = np.concatenate([np.repeat(np.arange(1, horizon + 1) * m, self.per_stage), [horizon * m] * c.shape[0]])
        cols = np.arange(horizon * m)
        self.row_of, self.col_of = np.nonzero(cols[None, :] < reach[:, None])
        self.pattern, self.nz = (self.row_of, self.col_of), self.row_of.size
        self._to_rows = sp.csr_matrix((np.ones(self.nz), (np.arange(self.nz), self.row_of)), shape=(self.nz, self.rows))

    def __call__(self, x0: np.ndarray, z: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(H (B, R), the Jacobian's entries (B, nz) in `pattern` order) at initial states x0 and plans z."""
        n, m, big_n, batch = self.n, self.m, self.horizon, x0.shape[0]
        j = self.per_stage
        sens = np.zeros((batch, n, big_n * m))
        x, rows, grads = x0, [], []
        with np.errstate(all="ignore"):
            for k in range(big_n):
                t = np.full((batch, 1), (k + 1) * self.dt)
                out = self._stage(x, z[:, k * m : (k + 1) * m], p, t)[:, :, 0]
                a = out[:, n : n + n * n].reshape(batch, n, n).transpose(0, 2, 1)
                b = out[:, n + n * n : n + n * n + n * m].reshape(batch, m, n).transpose(0, 2, 1)
                dh = out[:, n + n * n + n * m + j :].reshape(batch, n, j).transpose(0, 2, 1)
                sens = a @ sens
                sens[:, :, k * m : (k + 1) * m] += b
                rows.append(out[:, n + n * n + n * m : n + n * n + n * m + j])
                grads.append(dh @ sens)
                x = out[:, :n]
            out = self._terminal(x, p, np.full((batch, 1), big_n * self.dt))[:, :, 0]
            rows.append(out[:, : self.terminal_rows])
            grads.append(out[:, self.terminal_rows :].reshape(batch, n, -1).transpose(0, 2, 1) @ sens)
        jac = np.concatenate(grads, axis=1)
        return np.concatenate(rows, axis=1), jac[:, self.row_of, self.col_of]

    def row_sums(self, entries: np.ndarray) -> np.ndarray:
        """(B, nz) -> (B, R): each row's sum of the given per-entry values."""
        return np.asarray((self._to_rows.T @ entries.T).T)


class PredictiveSafetyFilter:
    """The predictive safety filter of `model` (a `SafetyFilter`): batched, warm-started from the shifted plan.

    `build` (optional) makes the rows' CasADi Function, e.g. compiled to C; the default runs it in CasADi's
    virtual machine. The filter keeps each item's last accepted plan: call `reset(batch)` between episodes.
    """

    def __init__(self, model: PredictiveModel, config: MPSFConfig = MPSFConfig(), build: Builder | None = None):
        self.model, self.config = model, config
        n, m, big_n = model.state_dim, model.action_dim, config.horizon
        self.low, self.high = np.asarray(model.low, dtype=float), np.asarray(model.high, dtype=float)
        self.centre, self.half = (self.low + self.high) / 2, (self.high - self.low) / 2
        w = np.ones(m) if config.weights is None else np.asarray(config.weights, dtype=float)
        if w.shape != (m,):
            raise ValueError(f"MPSFConfig.weights must have {m} entries (one per action), got {len(w)}")
        cost = w * self.half**2  # W in box-normalised units, scaled to a largest entry of 1
        cost = cost / cost.max()
        self.p_diag = 2.0 * np.concatenate([cost, np.tile(config.regularization * cost, big_n - 1)])
        self.rows = _Condensed(model, big_n, build)
        self.row_margin = np.where(np.arange(self.rows.rows) < self.rows.stage_rows, config.margin, 0.0)
        self._qp: CondensedBlockQP | None = None
        self._x_dim = n
        # a linear model's Jacobian, the same for every item and step (its QP matrix is set up once)
        zeros = [np.zeros((1, k)) for k in (n, m * big_n, len(model.param_columns))]
        self._fixed_jac = self.rows(*zeros)[1] if self.rows.linear else None
        self._dual_order = self._shifted_rows()
        self.reset(0)

    def _shifted_rows(self) -> np.ndarray:
        """For each QP row, the row whose dual it starts from: stage k + 1's rows (the last stage's own), the
        terminal rows' own, the box rows of action k + 1, the slack row's own."""
        big_n, m, r = self.config.horizon, self.model.action_dim, self.rows
        stage, box = np.arange(r.stage_rows), np.arange(big_n * m)
        stage = np.where(stage + r.stage_rows // big_n < r.stage_rows, stage + r.stage_rows // big_n, stage)
        terminal = np.arange(r.stage_rows, r.rows)
        box = r.rows + np.where(box + m < big_n * m, box + m, box)
        return np.concatenate([stage, terminal, box, [r.rows + big_n * m]]).astype(int)

    def osqp_settings(self) -> dict:
        from .qp_osqp import osqp_options

        # the rows are unit-normalised already (and OSQP's scaling was measured slower here)
        return osqp_options(self.config, rho=0.1, scaling=0)

    def reset(self, batch: int) -> None:
        """Forget every plan (a new episode); the OSQP problem is kept for the same batch size."""
        big_n, m = self.config.horizon, self.model.action_dim
        self._plan = np.zeros((batch, big_n, m))  # box-normalised
        self._value = np.full(batch, np.nan)  # the safety value each plan had
        self._age = np.full(batch, big_n)  # periods since the plan was made (N: no plan left)
        if self._qp is not None and self._qp.items != batch:
            self._qp = None

    def _problem(self, batch: int, values: np.ndarray) -> CondensedBlockQP:
        if self._qp is None or self._qp.items != batch:
            r = self.rows
            self._qp = CondensedBlockQP(
                batch, r.rows, r.pattern, values, self.p_diag, self.config.slack_penalty, self.osqp_settings()
            )
        return self._qp

    def _reference(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """(B, N, m) box-normalised reference: the last plan shifted by one more period (its last action held);
        where no plan is left, the emergency action at the current state held."""
        big_n, batch = self.config.horizon, x.shape[0]
        k = np.minimum(np.arange(big_n)[None, :] + self._age[:, None] + 1, big_n - 1)
        ref = self._plan[np.arange(batch)[:, None], k]
        none = self._age >= big_n - 1
        if none.any():
            with np.errstate(all="ignore"):
                hold = (self._emergency(x[none], p[none]) - self.centre) / self.half
            ref[none] = hold[:, None, :]
        return ref

    def _emergency(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            u = np.asarray(self.model.emergency(x, p), dtype=float).reshape(x.shape[0], self.model.action_dim)
        return clip_to_box(u, self.low, self.high)

    def filter(self, state: np.ndarray, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        m = self.model.action_dim
        state = check_batch("state", state)
        nominal = check_batch("nominal action", nominal, m)
        batch = state.shape[0]
        if nominal.shape[0] != batch:
            raise ValueError(f"state and nominal action batches differ: {batch} and {nominal.shape[0]}")
        if batch != self._plan.shape[0]:
            self.reset(batch)
        if batch == 0:
            empty = np.zeros(0, bool)
            return np.zeros((0, m)), FilterReport(empty, np.zeros(0), np.zeros(0, object), empty)
        x, p = self.model.split(state)
        ref = self._reference(x, p)
        plan, value, ok, extras = self._solve(x, p, ref, nominal)
        return self._apply(x, p, nominal, plan, value, ok, extras)

    def _solve(self, x, p, ref, nominal):
        """One real-time iteration for the batch: (plan (B, N, m) box-normalised, safety value, accepted, extras)."""
        r, c, m = self.rows, self.config, self.model.action_dim
        batch = x.shape[0]
        z_ref = ref.reshape(batch, -1)
        h, jac = r(x, z_ref, p)
        with np.errstate(all="ignore"):
            usable = np.all(np.isfinite(h) & (np.abs(h) <= DATA_LIMIT), axis=1)
            usable &= np.all(np.isfinite(jac) & (np.abs(jac) <= DATA_LIMIT), axis=1)
            usable &= np.all(np.abs(x) <= DATA_LIMIT, axis=1) & np.all(np.abs(p) <= DATA_LIMIT, axis=1)
        h = np.where(usable[:, None], h, 0.0)
        jac = np.where(usable[:, None], jac, 0.0) if self._fixed_jac is None else np.repeat(self._fixed_jac, batch, 0)
        norm = np.sqrt(r.row_sums(jac**2))
        scale = np.where(norm > 1e-9 * max(norm.max(), 1.0), norm, 1.0)  # rows no action moves keep their units
        values = jac / scale[:, r.row_of]
        bounds = np.where(usable[:, None], (self.row_margin - h) / scale, -np.inf)
        bounds = np.where(usable[:, None], bounds + r.row_sums(values * z_ref[:, r.col_of]), -np.inf)
        target = z_ref.copy()
        target[:, :m] = np.where(usable[:, None], (nominal - self.centre) / self.half, z_ref[:, :m])
        if c.solver == "ipm":
            sol, converged, iters = self._solve_ipm(values, bounds, target)
        else:
            qp = self._problem(batch, values)
            sol, status, iters = qp.solve(values, bounds, target, z_ref, self._dual_order, not r.linear)
            converged = np.full(batch, qp.converged(status))
        z, slack = sol[:, :-1], sol[:, -1]
        with np.errstate(all="ignore"):
            moved = r.row_sums(values * z[:, r.col_of])  # G_n ũ
            violation = np.max(bounds - moved, axis=1, initial=-np.inf)
            ok = usable & converged & np.all(np.isfinite(sol), axis=1)
            ok &= (slack <= c.feasibility_tol) & (violation <= c.feasibility_tol)
            predicted = (moved - bounds) * scale  # linearised h_j(x_k) − margin (terminal rows: c)
        stage = predicted[:, : r.stage_rows]
        value = np.min(stage, axis=1, initial=np.inf)
        plan = np.clip(np.where(ok[:, None], z, z_ref), -1.0, 1.0).reshape(batch, -1, m)
        extras = {"slack": np.where(ok, slack, np.nan), "iterations": np.full(batch, iters)}
        return plan, value, ok, extras

    def _solve_ipm(self, values, bounds, target):
        """The batch's QPs by the dense interior-point method: (z (B, m N + 1), converged (B,), iterations)."""
        r, nv = self.rows, self.p_diag.size
        batch = values.shape[0]
        g = np.zeros((batch, r.rows, nv + 1))
        g[:, r.row_of, r.col_of] = values
        # the shared slack, as penalty x slack (so that every cost gradient is O(1) and the tolerances with it)
        g[:, :, nv] = 1.0 / self.config.slack_penalty
        q = np.concatenate([-self.p_diag * target, np.ones((batch, 1))], axis=1)
        low, high = np.append(-np.ones(nv), 0.0), np.append(np.ones(nv), 1e6)
        z, converged, iters = solve_qps(
            np.append(self.p_diag, 0.0), q, g, bounds, low, high, self.config.max_iter, self.config.tolerance
        )
        z[:, -1] /= self.config.slack_penalty
        return z, converged, iters

    def _apply(self, x, p, nominal, plan, value, ok, extras):
        """The action of each item from its new plan, its last plan, or the emergency action; the report."""
        big_n, batch = self.config.horizon, x.shape[0]
        box_nominal = clip_to_box(nominal, self.low, self.high)
        u0 = self.centre + self.half * plan[:, 0]
        close = np.all(np.abs(u0 - box_nominal) <= self.config.passthrough_tol * self.half, axis=1)
        clipped = ~np.all(box_nominal == nominal, axis=1)
        keep = ok & close
        plan[keep, 0] = (box_nominal[keep] - self.centre) / self.half
        self._plan[ok], self._value[ok], self._age[ok] = plan[ok], value[ok], 0
        failed = ~ok
        self._age[failed] = np.minimum(self._age[failed] + 1, big_n)
        left = failed & (self._age < big_n)
        gone = failed & ~left
        action = self.centre + self.half * self._plan[np.arange(batch), np.minimum(self._age, big_n - 1)]
        action[keep] = box_nominal[keep]
        if gone.any():
            action[gone] = self._emergency(x[gone], p[gone])
        action = clip_to_box(action, self.low, self.high)
        status = np.full(batch, STATUS_SOLVED, dtype=object)
        status[keep] = STATUS_PASSTHROUGH
        status[keep & clipped] = STATUS_CLIPPED
        status[left], status[gone] = STATUS_FALLBACK, STATUS_FAILED
        safety = np.where(ok | left, self._value, np.nan)
        safety[gone] = np.nan
        intervened = ~np.all(action == nominal, axis=1) | failed  # every fallback counts as an intervention
        extras = extras | {
            "plan": self.centre + self.half * self._plan,
            "plan_age": self._age.copy(),
        }
        return action, FilterReport(intervened, safety, status, failed, extras)


class IpoptPredictiveFilter:
    """The filter's condensed problem with hard rows, solved to convergence by IPOPT (CasADi nlpsol) item by item.

    The same cost, rows, box and reference (the shifted plan) as `PredictiveSafetyFilter`; an item IPOPT does not
    solve gets the model's emergency action (`STATUS_FAILED`). One nlpsol call per item: it does not batch.
    """

    def __init__(self, model: PredictiveModel, config: MPSFConfig = MPSFConfig(), options: dict | None = None):
        self.inner = PredictiveSafetyFilter(model, config)  # the cost, the box and the plan memory
        m, big_n = model.action_dim, config.horizon
        x0, z, p, h, _ = condensed_rows(model, big_n)
        target, z_ref = ca.SX.sym("target", m), ca.SX.sym("z_ref", m * big_n)
        d = ca.vertcat(z[:m] - target, z[m:] - z_ref[m:])
        cost = 0.5 * ca.dot(ca.DM(self.inner.p_diag) * d, d)
        opts: dict[str, Any] = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-9}
        nlp = {"x": z, "p": ca.vertcat(x0, p, target, z_ref), "f": cost, "g": h}
        self.solver = ca.nlpsol("mpsf_ipopt", "ipopt", nlp, opts | (options or {}))
        self.lbg = self.inner.row_margin

    def reset(self, batch: int) -> None:
        self.inner.reset(batch)

    def solve(self, state: np.ndarray, nominal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(plans (B, N, m) in physical units, solved (B,) bool) from the current references; no memory update."""
        f = self.inner
        m, big_n = f.model.action_dim, f.config.horizon
        state, nominal = check_batch("state", state), check_batch("nominal action", nominal, m)
        if state.shape[0] != f._plan.shape[0]:
            f.reset(state.shape[0])
        x, p = f.model.split(state)
        ref = f._reference(x, p).reshape(len(x), -1)
        target = (nominal - f.centre) / f.half
        plans, solved = np.zeros((len(x), big_n, m)), np.zeros(len(x), bool)
        for i in range(len(x)):  # nlpsol takes one problem at a time
            sol = self.solver(
                x0=ref[i], p=np.concatenate([x[i], p[i], target[i], ref[i]]), lbx=-1.0, ubx=1.0, lbg=self.lbg
            )
            plans[i] = np.asarray(sol["x"]).reshape(big_n, m)
            solved[i] = bool(self.solver.stats()["success"])
        return f.centre + f.half * np.clip(plans, -1.0, 1.0), solved

    def filter(self, state: np.ndarray, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        f = self.inner
        plans, solved = self.solve(state, nominal)
        x, p = f.model.split(check_batch("state", state))
        action = plans[:, 0].copy()
        if (~solved).any():
            action[~solved] = f._emergency(x[~solved], p[~solved])
        f._plan[solved] = (plans[solved] - f.centre) / f.half
        f._age[solved] = 0
        f._age[~solved] = f.config.horizon
        status = np.where(solved, STATUS_SOLVED, STATUS_FAILED).astype(object)
        intervened = ~np.all(action == nominal, axis=1)
        return action, FilterReport(intervened, np.full(len(action), np.nan), status, ~solved)
