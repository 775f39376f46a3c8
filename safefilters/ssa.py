"""The Safe Set Algorithm (SSA; Liu & Tomizuka 2014) as a reusable QP safety filter.

Two parts, kept apart (SPARK-style: the safety index is a monitor, the filter only uses it):

- `CapsulePairIndex`: the safety index of every capsule pair between a controlled two-link arm and
  an obstacle arm whose joint state is measured,

      φ = D² − d² − k ḋ,      D = d_min + r_robot + r_obstacle,

  with `d` the distance between the links' centre-line segments (so `d − r_robot − r_obstacle` is
  the capsule clearance and `d_min` the clearance the index keeps), and its Lie derivatives
  `φ̇ = L_f φ + L_g φ · u`, batched in torch for a whole batch at once.
- `SSAFilter`: per batch item the QP

      min ||u − u_nom||²_W   s.t.   L_g φ_i · u ≤ −η − L_f φ_i  for every pair with φ_i ≥ 0,
                                    u_min ≤ u ≤ u_max,

  solved with OSQP through problem objects that are set up once per batch size and then only
  updated and warm-started. `ssa_cvxpy_problem` builds the same QP in cvxpy for users who want to
  add their own constraints.

The Lie derivatives are those of the rigid-body arm. An arm's drive speed limit
(`ArmParams.max_joint_speed`) is not modelled: it only bites at the limit, where the QP's answer
is usually a brake (which the limit never blocks); this is part of what makes this SSA "naive".

Lie derivatives (what is kept). Let p(s) be the witness point on the robot link and h(t) the one on
the obstacle link, r = p − h, d = |r|, n = r / d, v = ṗ − ḣ (at fixed s, t). Then

    ḋ = n·v                                   (exact: envelope theorem),
    d̈ = n·(p̈ − ḧ) + (|v|² − ḋ²) / d + W,      W = the witness-motion term below,
    p̈ = J_p(s) q̈ + J̇_p(s) q̇,   q̈ = M⁻¹(u − C q̇ − b q̇)  (affine in u; b the drives' friction),
    ḧ = J̇_h(t) q̇_h            (obstacle: measured velocity, zero joint acceleration),

so `φ̇ = −2 d ḋ − k d̈` with `L_g φ = −k nᵀ J_p(s) M⁻¹` and everything else in `L_f φ`.

The standard approximation holds the witness parameters s, t fixed when differentiating
(`witness_motion=False`): exact wherever the witness points sit at segment ends, but where one is
interior (in the plane at most one is, unless the segments touch or are parallel) it drops
W = (I − n nᵀ)(e_p ṡ − e_h ṫ)·v / d + n·(ė_p ṡ − ė_h ṫ), with e the link vectors and ṡ, ṫ from
differentiating the optimality conditions r·e_p = 0, r·e_h = 0. W depends on the state only (not
on u), so keeping it (the default, `witness_motion=True`) changes L_f φ only, and makes φ̇ the exact
derivative of φ along the dynamics (tests check both forms against finite differences; on random
near-contact states the fixed-witness form is off by up to ~5 in φ̇ units, the exact one by 1e-6).

The obstacle's joint accelerations are taken as zero (its torques are unknown); its points keep
the centripetal acceleration J̇ q̇ of an arm coasting at constant joint speed, which is exact
kinematics for that assumption and costs nothing.

Infeasible QPs (checked exactly per item by enumerating the vertices of the 2-D feasible polygon)
are solved in their slack-relaxed form `min ||u − u_nom||²_W + ρ ||σ||², G u − σ ≤ h, σ ≥ 0, box`,
with every row scaled to unit ‖L_g φ_i‖ first (the same half-planes; σ_i is then the torque-space
distance to half-plane i, and OSQP converges in tens of iterations instead of thousands), reported
as `STATUS_RELAXED` with `fallback_used` and the violation (in φ̇ units) in `extras["violation"]`.
If OSQP fails outright for an item, the emergency action is the box corner that minimises φ̇ of
that item's most critical pair (bang-bang, u_j = u_min,j if (L_g φ)_j > 0 else u_max,j), reported as
`STATUS_FAILED`. The nominal action is never returned silently for an item that needs the QP.

This module imports neither `slide` nor `comparisons`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import osqp
import scipy.sparse as sp
import torch

from .arm import TORCH_OPS, ArmParams, ee_jacobian, ee_jacobian_dot_qd, forward_dynamics, kinematics
from .geometry import segment_distance
from .interface import (STATUS_FAILED, STATUS_PASSTHROUGH, STATUS_RELAXED, STATUS_SOLVED, FilterReport,
                        check_batch, clip_to_box)

Tensor = torch.Tensor
N_PAIRS = 4  # robot link i (0: base-elbow, 1: elbow-end effector) x obstacle link j; pair index 2 i + j
BOX_TOL = 1e-9  # the final action is within this of the box (it is clipped, then asserted)


@dataclass(frozen=True)
class SSAConfig:
    """Safety-index and QP parameters. The index defaults were tuned on the tabletop scene.

    Tuning (never on the reported seed 0): closed-loop runs against the influenceable human, 500
    trials of seed 1, over d_min in {0.02, 0.05, 0.08}, k in {0.02, 0.05, 0.1}, eta in
    {0.05, 0.1, 0.2} (an earlier, coarser pass covered d_min up to 0.15, k up to 0.4, eta down to
    0.01: larger k and d_min collided or timed out more); the five best by completion rate
    (= reached an object without a collision) were rerun on 500 trials of seed 2, and the best over
    both seeds was kept: d_min 0.05, k 0.05, eta 0.1 (2.3% collisions, 93.6% completions on those
    1000 trials; NoSafety on seed 1: 21.2% collisions).
    """

    d_min: float = 0.05  # m: capsule-surface clearance the index keeps (φ ≥ 0 inside it, at rest)
    k: float = 0.05  # m·s: weight of the approach speed −ḋ in φ (larger reacts earlier)
    eta: float = 0.1  # m²/s: required decrease rate of φ where φ ≥ 0
    weights: tuple = (1.0, 1.0)  # W: the diagonal (one weight per joint) or a full symmetric PD matrix
    slack_weight: float = 100.0  # ρ on the squared slack (torque-space distance, N·m) of the relaxed QP
    eps_abs: float = 1e-8  # OSQP absolute tolerance (solutions are then polished)
    eps_rel: float = 1e-8  # OSQP relative tolerance
    max_iter: int = 20000  # OSQP iteration cap
    polish: bool = True  # OSQP solution polishing (exact active-set solve after ADMM)
    feasibility_tol: float = 1e-9  # relative tolerance of the exact per-item feasibility check
    constraint_tol: float = 1e-6  # a solved item's hard constraints must hold to this, else it is re-solved
    layout: str = "per_item"  # "per_item": one OSQP problem per item; "block": one block-diagonal problem
    witness_motion: bool = True  # keep the ṡ, ṫ terms of d̈ (exact); False: witness points held fixed

    def __post_init__(self):
        if not (self.d_min >= 0 and self.k >= 0 and self.eta >= 0):
            raise ValueError(f"d_min, k, eta must be >= 0, got {self.d_min}, {self.k}, {self.eta}")
        if self.slack_weight <= 0:
            raise ValueError(f"slack_weight must be > 0, got {self.slack_weight}")
        if self.layout not in ("block", "per_item"):
            raise ValueError(f"layout must be 'block' or 'per_item', got {self.layout!r}")
        weight_matrix(self.weights, 2)  # validates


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


# --- the safety index (monitor) ----------------------------------------------------------------


@dataclass
class IndexTerms:
    """The safety index of each capsule pair and its Lie derivatives, numpy, pairs as 2 i + j."""

    phi: np.ndarray  # (B, P) safety index φ
    lf: np.ndarray  # (B, P) L_f φ (drift part of φ̇)
    lg: np.ndarray  # (B, P, m) L_g φ (φ̇ = lf + lg · u)
    distance: np.ndarray  # (B, P) centre-line distance d
    distance_dot: np.ndarray  # (B, P) ḋ
    s: np.ndarray  # (B, P) witness parameter on the robot link
    t: np.ndarray  # (B, P) witness parameter on the obstacle link

    def phi_dot(self, u: np.ndarray) -> np.ndarray:
        """φ̇ (B, P) under robot torques u (B, m)."""
        return self.lf + np.einsum("bpm,bm->bp", self.lg, u)


def _arm_point_terms(p: ArmParams, x: Tensor):
    """Elbow and end-effector positions, Jacobians (B, 2, 2) and J̇ q̇ (B, 2) of one arm."""
    q1, q2, qd1, qd2 = x.unbind(-1)
    l1 = p.link_lengths[0]
    t1 = q1 + p.base_angle
    ex, ey, px, py = kinematics(p, q1, q2, TORCH_OPS)
    zero = torch.zeros_like(q1)
    s1, c1 = torch.sin(t1), torch.cos(t1)
    j_elbow = torch.stack([torch.stack([-l1 * s1, zero], -1), torch.stack([l1 * c1, zero], -1)], -2)
    jd_elbow = torch.stack([-l1 * c1 * qd1 * qd1, -l1 * s1 * qd1 * qd1], -1)
    j11, j12, j21, j22 = ee_jacobian(p, q1, q2, TORCH_OPS)
    j_ee = torch.stack([torch.stack([j11, j12], -1), torch.stack([j21, j22], -1)], -2)
    jd_ee = torch.stack(ee_jacobian_dot_qd(p, q1, q2, qd1, qd2, TORCH_OPS), -1)
    base = torch.tensor(p.base, dtype=x.dtype).expand(x.shape[0], 2)
    return base, torch.stack([ex, ey], -1), torch.stack([px, py], -1), j_elbow, jd_elbow, j_ee, jd_ee


def _witness_jacobians(terms, w: Tensor):
    """Jacobians (B, 2 links, 2 pair partners, 2, 2) and J̇ q̇ (..., 2) of the witness points.

    Link 0 (base-elbow): p = base + w (elbow − base); link 1 (elbow-ee): p = elbow + w (ee − elbow).
    `w` has shape (B, 2 links, 2 partners) and is the witness parameter on this arm's link.
    """
    _, _, _, je, jde, jp, jdp = terms
    wl0, wl1 = w[:, 0][..., None, None], w[:, 1][..., None, None]  # (B, 2, 1, 1)
    j0 = wl0 * je[:, None]
    j1 = (1 - wl1) * je[:, None] + wl1 * jp[:, None]
    jd0 = w[:, 0][..., None] * jde[:, None]
    jd1 = (1 - w[:, 1][..., None]) * jde[:, None] + w[:, 1][..., None] * jdp[:, None]
    return torch.stack([j0, j1], 1), torch.stack([jd0, jd1], 1)


class CapsulePairIndex:
    """SSA safety index φ = D² − d² − k ḋ for the 4 link pairs of a controlled arm and an obstacle arm.

    `evaluate(x_robot, x_obstacle)` takes joint states (q1, q2, q̇1, q̇2) of both arms, (B, 4) each,
    and returns `IndexTerms` for all pairs at once. See the module docstring for the derivation.
    """

    def __init__(self, robot: ArmParams, obstacle: ArmParams, d_min: float, k: float, witness_motion: bool = True,
                 min_distance: float = 1e-6):
        self.robot, self.obstacle = robot, obstacle
        self.witness_motion = witness_motion
        self.d_min, self.k = float(d_min), float(k)
        self.safe_distance = self.d_min + robot.link_radius + obstacle.link_radius  # D, centre-line
        self.min_distance = min_distance  # guards 1/d where the centre lines touch (deep collision)

    @staticmethod
    def _link_vectors(terms, qd: Tensor) -> tuple[Tensor, Tensor]:
        """Link direction vectors e (B, 2, 2) and their rates ė (B, 2, 2) of one arm."""
        base, elbow, ee, je, _, jp, _ = terms
        ve, vp = (je @ qd[..., None]).squeeze(-1), (jp @ qd[..., None]).squeeze(-1)
        return torch.stack([elbow - base, ee - elbow], 1), torch.stack([ve, vp - ve], 1)

    def _witness_motion_term(self, rt, ot, qd_r, qd_o, sd, n, v, d) -> Tensor:
        """The part of d̈ due to the witness points sliding along their links (ṡ, ṫ ≠ 0).

        Interior witness parameters satisfy r·e_p = 0 (s) and r·e_h = 0 (t); differentiating these
        optimality conditions in time gives ṡ, ṫ (state-only, no u). Then
        d̈ gains (I − n nᵀ)(e_p ṡ − e_h ṫ)·v / d + n·(ė_p ṡ − ė_h ṫ). Zero where s, t sit at ends.
        """
        ep, epd = self._link_vectors(rt, qd_r)
        eh, ehd = self._link_vectors(ot, qd_o)
        ep, epd = ep[:, :, None], epd[:, :, None]  # (B, i, 1, 2)
        eh, ehd = eh[:, None], ehd[:, None]  # (B, 1, j, 2)
        r = sd.point_p - sd.point_q
        dot = lambda a, b: (a * b).sum(-1)  # noqa: E731
        app, ahh, aph = dot(ep, ep), dot(eh, eh), dot(ep, eh)
        bp, bh = dot(v, ep) + dot(r, epd), dot(v, eh) + dot(r, ehd)
        s_in = (sd.s > 0) & (sd.s < 1) & (app > 1e-12)
        t_in = (sd.t > 0) & (sd.t < 1) & (ahh > 1e-12)
        # both interior: solve [[app, -aph], [aph, -ahh]] [ṡ, ṫ] = -[bp, bh] (singular when parallel)
        det = aph * aph - app * ahh
        det_ok = det.abs() > 1e-9 * app * ahh
        det_s = torch.where(det_ok, det, torch.ones_like(det))
        sd2 = torch.where(det_ok, (ahh * bp - aph * bh) / det_s, torch.zeros_like(det))
        td2 = torch.where(det_ok, (aph * bp - app * bh) / det_s, torch.zeros_like(det))
        sdot = torch.where(s_in & t_in, sd2, torch.where(s_in, -bp / app.clamp(min=1e-12), torch.zeros_like(bp)))
        tdot = torch.where(s_in & t_in, td2, torch.where(t_in, bh / ahh.clamp(min=1e-12), torch.zeros_like(bh)))
        slide = ep * sdot[..., None] - eh * tdot[..., None]
        slide_perp = slide - n * dot(n, slide)[..., None]
        return dot(slide_perp, v) / d + dot(n, epd * sdot[..., None] - ehd * tdot[..., None])

    def evaluate(self, x_robot, x_obstacle) -> IndexTerms:
        xr = torch.as_tensor(np.asarray(x_robot, dtype=float))
        xo = torch.as_tensor(np.asarray(x_obstacle, dtype=float))
        b = xr.shape[0]
        rt, ot = _arm_point_terms(self.robot, xr), _arm_point_terms(self.obstacle, xo)
        rseg = torch.stack([torch.stack([rt[0], rt[1]], 1), torch.stack([rt[1], rt[2]], 1)], 1)  # (B,2,2,2)
        oseg = torch.stack([torch.stack([ot[0], ot[1]], 1), torch.stack([ot[1], ot[2]], 1)], 1)
        rp = rseg[:, :, None].expand(b, 2, 2, 2, 2)  # (B, i_robot, j_obstacle, end, xy)
        op = oseg[:, None, :].expand(b, 2, 2, 2, 2)
        sd = segment_distance(rp[..., 0, :], rp[..., 1, :], op[..., 0, :], op[..., 1, :])
        n = sd.normal  # (B, 2, 2, 2), from the obstacle's witness point to the robot's
        d = sd.distance.clamp(min=self.min_distance)

        jr, jdr = _witness_jacobians(rt, sd.s)  # (B, i, j, 2, 2), (B, i, j, 2)
        jo, jdo = _witness_jacobians(ot, sd.t.transpose(1, 2))  # indexed (B, j, i, ...)
        jo, jdo = jo.transpose(1, 2), jdo.transpose(1, 2)

        qd_r, qd_o = xr[:, 2:4], xo[:, 2:4]
        v = (jr @ qd_r[:, None, None, :, None]).squeeze(-1) - (jo @ qd_o[:, None, None, :, None]).squeeze(-1)
        ddot = (n * v).sum(-1)
        vperp2 = ((v * v).sum(-1) - ddot * ddot).clamp(min=0)

        # robot joint accelerations, affine in u: q̈ = a0 + Minv u (from the one arm definition)
        q1, q2, qd1, qd2 = xr.unbind(-1)
        z, o = torch.zeros_like(q1), torch.ones_like(q1)
        a0 = torch.stack(forward_dynamics(self.robot, q1, q2, qd1, qd2, z, z, TORCH_OPS), -1)
        m1 = torch.stack(forward_dynamics(self.robot, q1, q2, qd1, qd2, o, z, TORCH_OPS), -1) - a0
        m2 = torch.stack(forward_dynamics(self.robot, q1, q2, qd1, qd2, z, o, TORCH_OPS), -1) - a0
        minv = torch.stack([m1, m2], -1)  # (B, 2, 2): column j = response to unit torque j

        acc_drift = (jr @ a0[:, None, None, :, None]).squeeze(-1) + jdr - jdo  # p̈ − ḧ at u = 0
        dd_drift = (n * acc_drift).sum(-1) + vperp2 / d
        if self.witness_motion:
            dd_drift = dd_drift + self._witness_motion_term(rt, ot, qd_r, qd_o, sd, n, v, d)
        big_d = self.safe_distance
        phi = big_d**2 - d * d - self.k * ddot
        lf = -2 * d * ddot - self.k * dd_drift
        lg = -self.k * (n[..., None, :] @ jr @ minv[:, None, None]).squeeze(-2)  # (B, i, j, 2)
        flat = lambda a: a.reshape(b, N_PAIRS, *a.shape[3:]).numpy()  # noqa: E731
        return IndexTerms(flat(phi), flat(lf), flat(lg), flat(sd.distance), flat(ddot), flat(sd.s), flat(sd.t))


# --- the QP data and an exact feasibility check --------------------------------------------------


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


# --- OSQP problems, set up once per batch size -------------------------------------------------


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


class _BlockQP:
    """N stacked per-item QPs in one block-diagonal OSQP problem of fixed sparsity.

    Variables per item: u (m), σ (P). Rows per item: P pair rows g·u − σ <= h (inactive: upper = ∞),
    m box rows, P slack rows 0 <= σ <= 0 (hard) or ∞ (relaxed). Only the g entries of A, q, l and u
    change between steps; the problem is updated and warm-started, never rebuilt.
    """

    def __init__(self, nitems: int, w: np.ndarray, rho: float, low: np.ndarray, high: np.ndarray, settings: dict):
        m, p = w.shape[0], N_PAIRS
        self.n_items, self.m, self.p = nitems, m, p
        nv, nr = m + p, p + m + p
        self.nv, self.nr = nv, nr
        # P block: upper triangle of W, then ρ on the slack diagonal
        pb = sp.block_diag([sp.triu(sp.csc_matrix(w)), rho * sp.eye(p)], format="csc")
        # A block (dense pattern of g kept with explicit entries, so Ax has a fixed layout)
        rows, cols, vals = [], [], []
        for j in range(m):
            for k in range(p):
                rows.append(k), cols.append(j), vals.append(1.0)  # g placeholders
            rows.append(p + j), cols.append(j), vals.append(1.0)  # box
        for k in range(p):
            rows += [k, p + m + k]
            cols += [m + k, m + k]
            vals += [-1.0, 1.0]
        ab = sp.csc_matrix((vals, (rows, cols)), shape=(nr, nv))
        ab.sort_indices()
        # positions of g_{k, j} inside one block's data: column j holds rows 0..p-1 then the box row
        self._g_pos = np.array([[ab.indptr[j] + k for j in range(m)] for k in range(p)])  # (p, m)
        self.P = sp.block_diag([pb] * nitems, format="csc")
        self.A = sp.block_diag([ab] * nitems, format="csc")
        self.A.sort_indices()
        self._block_nnz = ab.nnz
        self._ax = np.tile(ab.data, nitems)
        self._ax_idx = (np.arange(nitems)[:, None, None] * ab.nnz + self._g_pos[None]).reshape(nitems, p, m)
        self.low, self.high = low, high
        self.q = np.zeros(nitems * nv)
        self.l = np.tile(np.concatenate([np.full(p, -np.inf), low, np.zeros(p)]), nitems)
        self.u = np.tile(np.concatenate([np.full(p, np.inf), high, np.zeros(p)]), nitems)
        self.solver = osqp.OSQP()
        self.solver.setup(self.P, self.q, self.A, self.l, self.u, **settings)
        self.w = w

    def solve(self, use: np.ndarray, g: np.ndarray, h: np.ndarray, active: np.ndarray, relaxed: np.ndarray,
              u_nom: np.ndarray):
        """Solve for the items in `use` (bool (N,)); others get a trivial problem. Returns x, status."""
        n, m, p, nv, nr = self.n_items, self.m, self.p, self.nv, self.nr
        gg = np.where((use[:, None] & active)[..., None], g, 0.0)
        self._ax[self._ax_idx] = gg
        q = np.zeros((n, nv))
        q[use, :m] = -u_nom[use] @ self.w
        up = np.empty((n, nr))
        up[:, :p] = np.where(use[:, None] & active, h, np.inf)
        up[:, p:p + m] = self.high
        up[:, p + m:] = np.where((use & relaxed)[:, None] & active, np.inf, 0.0)
        self.solver.update(q=q.ravel(), u=up.ravel(), Ax=self._ax)
        x, status_val, iters = _osqp_solve(self.solver)
        x = np.full(n * nv, np.nan) if x is None else np.array(x, dtype=float)  # a copy, not a view
        x = x.reshape(n, nv)
        return x[:, :m], x[:, m:], np.full(n, status_val), np.full(n, iters)


class _PerItemQP:
    """One small OSQP problem per item (each one block of `_BlockQP`), set up on first use."""

    def __init__(self, nitems: int, w: np.ndarray, rho: float, low: np.ndarray, high: np.ndarray, settings: dict):
        self.args = (w, rho, low, high, settings)
        self.items: list[_BlockQP | None] = [None] * nitems
        self.m, self.p = w.shape[0], N_PAIRS

    def solve(self, use, g, h, active, relaxed, u_nom):
        n, m, p = len(self.items), self.m, self.p
        uu, ss = np.full((n, m), np.nan), np.full((n, p), np.nan)
        status, iters = np.zeros(n, int), np.zeros(n, int)
        one = np.ones(1, bool)
        for i in np.flatnonzero(use):
            qp = self.items[i]
            if qp is None:
                qp = self.items[i] = _BlockQP(1, *self.args)
            sl = slice(i, i + 1)
            a, b, st, it = qp.solve(one, g[sl], h[sl], active[sl], relaxed[sl], u_nom[sl])
            uu[i], ss[i], status[i], iters[i] = a[0], b[0], st[0], it[0]
        return uu, ss, status, iters


OSQP_SOLVED = 1  # osqp status values (osqp.SolverStatus): solved
OSQP_SOLVED_INACCURATE = 2


class SSAQP:
    """A batch of SSA QPs `min ||u − u_nom||²_W s.t. g_k·u <= h_k (active k), low <= u <= high`.

    The generic solver part of the filter (no arm, no index): give it the rows and it returns the
    actions, per-item statuses and diagnostics. OSQP problems are set up once (per batch size for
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

    def __init__(self, low: np.ndarray, high: np.ndarray, config: SSAConfig = SSAConfig()):
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        if self.low.shape != (2,) or self.high.shape != (2,) or np.any(self.low > self.high):
            raise ValueError(f"the box must be two (2,) vectors with low <= high, got {low}, {high}")
        self.config = config
        self.w = weight_matrix(config.weights, 2)
        self._qps: dict[int, object] = {}

    def osqp_settings(self) -> dict:
        c = self.config
        return dict(verbose=False, eps_abs=c.eps_abs, eps_rel=c.eps_rel, max_iter=c.max_iter,
                    polishing=c.polish, polish_refine_iter=5, warm_starting=True, eps_prim_inf=1e-9,
                    eps_dual_inf=1e-9, adaptive_rho_interval=25)  # 25: OSQP's 50 stalls on some items

    def problem(self, batch: int):
        """The OSQP problem(s) for this batch size, set up on first use and then reused."""
        qp = self._qps.get(batch)
        if qp is None:
            cls = _BlockQP if self.config.layout == "block" else _PerItemQP
            qp = self._qps[batch] = cls(batch, self.w, self.config.slack_weight, self.low, self.high,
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
        if npair != N_PAIRS:
            raise ValueError(f"SSAQP takes {N_PAIRS} constraint rows per item, got {npair}")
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
            raise AssertionError("SSAQP produced an action outside the torque box")  # never expected
        resid = np.where(active, np.einsum("bpm,bm->bp", g, action) - h, np.nan)
        violation = np.where(active, resid, 0.0).clip(min=0).max(axis=1)
        return action, {"status": status, "fallback": fallback, "violation": violation, "residual": resid,
                        "box_violation": box_violation, "osqp_iter": iters}

    def feasible(self, g: np.ndarray, h: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Whether each item's hard QP is feasible (B,), the exact check the solver uses."""
        gn, hn, usable, blocked = normalize_rows(g, h, active, self.low, self.high)
        return self._feasible(gn, hn, usable, blocked)

    def _feasible(self, gn, hn, usable, blocked):
        return feasible_2d(gn, hn, usable, self.low, self.high, self.config.feasibility_tol) & ~blocked.any(1)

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
        tol = self.config.constraint_tol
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


# --- the filter ----------------------------------------------------------------------------------


class SSAFilter:
    """SSA QP filter for a controlled arm among the capsules of an obstacle arm (`SafetyFilter`).

    state (B, n) holds the robot's joint state (q1, q2, q̇1, q̇2) in `robot_columns` and the measured
    obstacle joint state in `obstacle_columns`; nominal (B, 2) are robot torques. Returns the
    filtered torques (always finite and inside the robot's torque box) and a `FilterReport`:

    - `safety_value`: max_i φ_i (φ ≥ 0: inside the index's unsafe set);
    - `solver_status`: passthrough (every φ < 0, or the nominal action already meets every active
      constraint: returned unchanged), solved, relaxed (infeasible: slack QP), failed (emergency:
      the box corner that decreases φ fastest for the pair of largest φ);
    - `extras`: `phi` (B, 4), `active` (B, 4), `violation` (B,) = max over active pairs of
      (L_gφ_i u − (−η − L_fφ_i))⁺, `residual` (B, 4) of every active constraint (NaN where
      inactive), `box_violation` (B,) of the solver's answer before the final clip, `osqp_iter` (B,).
    """

    def __init__(self, robot: ArmParams, obstacle: ArmParams, config: SSAConfig = SSAConfig(),
                 robot_columns: Sequence[int] = (0, 1, 2, 3), obstacle_columns: Sequence[int] = (4, 5, 6, 7)):
        self.robot, self.obstacle, self.config = robot, obstacle, config
        self.robot_columns, self.obstacle_columns = [int(c) for c in robot_columns], [int(c) for c in obstacle_columns]
        if len(self.robot_columns) != 4 or len(self.obstacle_columns) != 4:
            raise ValueError("robot_columns and obstacle_columns must each name 4 state columns (q1, q2, q̇1, q̇2)")
        if min(self.robot_columns + self.obstacle_columns) < 0:
            raise ValueError("state columns must be non-negative")
        self.index = CapsulePairIndex(robot, obstacle, config.d_min, config.k, config.witness_motion)
        self.qp = SSAQP(robot.torque_low, robot.torque_high, config)
        self.low, self.high = self.qp.low, self.qp.high
        self.timings: list[float] = []  # seconds per filter call

    def reset(self, batch: int) -> None:
        """Forget warm starts (a new batch of episodes)."""
        self.qp.reset()

    def constraints(self, state: np.ndarray) -> tuple[IndexTerms, np.ndarray, np.ndarray, np.ndarray]:
        """Index terms and the QP rows: g (B, 4, 2), h (B, 4), active (B, 4) with g·u <= h where active."""
        x = check_batch("state", state)
        need = max(self.robot_columns + self.obstacle_columns) + 1
        if x.shape[1] < need:
            raise ValueError(f"state must have at least {need} columns, got shape {x.shape}")
        terms = self.index.evaluate(x[:, self.robot_columns], x[:, self.obstacle_columns])
        return terms, terms.lg, -self.config.eta - terms.lf, terms.phi >= 0

    def filter(self, state: np.ndarray, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        t_start = time.perf_counter()
        x = check_batch("state", state)
        u_nom = check_batch("nominal", nominal, 2)
        if u_nom.shape[0] != x.shape[0]:
            raise ValueError(f"state and nominal batch sizes differ: {x.shape[0]} vs {u_nom.shape[0]}")
        terms, g, h, active = self.constraints(x)
        action, info = self.qp.solve(g, h, active, u_nom, priority=terms.phi)
        report = FilterReport(
            intervened=np.any(action != u_nom, axis=1),
            safety_value=terms.phi.max(axis=1),
            solver_status=info.pop("status"),
            fallback_used=info.pop("fallback"),
            extras={"phi": terms.phi, "active": active, **info},
        )
        self.timings.append(time.perf_counter() - t_start)
        return action, report

    # -- the same QP in cvxpy --
    def cvxpy_problem(self, state_row: np.ndarray, nominal_row: np.ndarray, relaxed: bool | None = None,
                      extra_constraints: Callable | None = None):
        """The QP of one state (n,) and nominal action (2,) as an `SSACvxpyQP`; relaxed=None picks
        the relaxed form exactly when the hard QP is infeasible."""
        x = np.asarray(state_row, dtype=float).reshape(1, -1)
        _, g, h, active = self.constraints(x)
        if relaxed is None:
            relaxed = not bool(self.qp.feasible(g, h, active)[0])
        return ssa_cvxpy_problem(g[0], h[0], active[0], np.asarray(nominal_row, float).reshape(-1), self.low,
                                 self.high, self.qp.w, relaxed=relaxed, slack_weight=self.config.slack_weight,
                                 extra_constraints=extra_constraints)


@dataclass
class SSACvxpyQP:
    """The SSA QP of one item as a cvxpy problem: `problem`, variable `u` (and `slack` if relaxed)."""

    problem: object
    u: object
    slack: object | None
    objective: object
    constraints: list = field(default_factory=list)

    def solve(self, **kwargs) -> np.ndarray:
        """Solve (kwargs go to cvxpy's `solve`); the optimal u, NaN if the solver found none."""
        self.problem.solve(**kwargs)
        return np.full(self.u.shape, np.nan) if self.u.value is None else np.asarray(self.u.value, dtype=float)


def ssa_cvxpy_problem(g: np.ndarray, h: np.ndarray, active: np.ndarray, nominal: np.ndarray, low: np.ndarray,
                      high: np.ndarray, weights=(1.0, 1.0), relaxed: bool = False, slack_weight: float = 100.0,
                      extra_constraints: Callable | None = None) -> SSACvxpyQP:
    """min ||u − u_nom||²_W (+ ρ||σ||²) s.t. g_k·u <= h_k (+ σ_k) for active k, low <= u <= high.

    Exactly the problem `SSAQP` gives OSQP: rows normalised to unit ‖g_k‖ (`normalize_rows`; the
    same half-planes, so the hard QP is unchanged, and the relaxed QP's slack σ_k is the torque-space
    distance to half-plane k), objective ½ (u − u_nom)ᵀ W (u − u_nom) + ½ ρ ||σ||² (the same
    minimiser as the unhalved one). `extra_constraints(u)` may return more cvxpy constraints.
    """
    import cvxpy as cp

    m = nominal.size
    w = weight_matrix(weights, m)
    u = cp.Variable(m, name="u")
    low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    g, h, usable, _ = normalize_rows(np.asarray(g, float)[None], np.asarray(h, float)[None],
                                     np.asarray(active, bool)[None], low, high)
    g, h = g[0], h[0]
    rows = np.flatnonzero(usable[0])
    obj = 0.5 * cp.quad_form(u - nominal, w)
    cons = [u >= low, u <= high]
    slack = None
    if rows.size:
        if relaxed:
            slack = cp.Variable(rows.size, nonneg=True, name="slack")
            cons.append(g[rows] @ u - slack <= h[rows])
            obj = obj + 0.5 * slack_weight * cp.sum_squares(slack)
        else:
            cons.append(g[rows] @ u <= h[rows])
    if extra_constraints is not None:
        cons += list(extra_constraints(u))
    objective = cp.Minimize(obj)
    return SSACvxpyQP(cp.Problem(objective, cons), u, slack, objective, cons)
