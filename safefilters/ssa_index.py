"""The SSA safety index of capsule pairs between a controlled two-link arm and a measured obstacle arm.

For every link pair (robot link i, obstacle link j; pair index 2 i + j)

    φ = D² − d² − k ḋ,      D = d_min + r_robot + r_obstacle,

with `d` the distance between the links' centre-line segments (so `d − r_robot − r_obstacle` is
the capsule clearance and `d_min` the clearance the index keeps), and its Lie derivatives
`φ̇ = L_f φ + L_g φ · u`, batched for a whole batch at once. The index is a monitor: it
knows nothing of the QP that uses it (`safefilters.qp`).

It is written once over an array backend (`safefilters.geometry.array_ops`) and evaluated in
float64 with numpy (`backend="numpy"`, the default: no torch needed) or with torch
(`backend="torch"`, torch imported on first use: the arithmetic the paper's tables were made with,
bit for bit, which the tabletop scene's methods ask for). The choice is always explicit, never read
from what happens to be imported. The two agree to rounding (a few 1e-16 on the scene's states):
torch's sin, cos and vector norm round some last bits differently from numpy's (torch's norm fuses
a multiply-add), so a closed loop run with one is not bit-for-bit the one run with the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from .arm import NUMPY_OPS, ArmParams, ee_jacobian, ee_jacobian_dot_qd, forward_dynamics, kinematics
from .geometry import NUMPY_ARRAY_OPS, segment_distance, torch_array_ops

__all__ = ["CapsulePairIndex", "IndexTerms", "N_PAIRS", "INDEX_BACKENDS", "check_backend"]

N_PAIRS = 4  # robot link i (0: base-elbow, 1: elbow-end effector) x obstacle link j; pair index 2 i + j
INDEX_BACKENDS = ("numpy", "torch")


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


def check_backend(backend: str, name: str = "backend") -> str:
    """`backend` if it is one of INDEX_BACKENDS, else a ValueError naming the option `name`."""
    if backend not in INDEX_BACKENDS:
        raise ValueError(f"{name} must be one of {', '.join(INDEX_BACKENDS)}, got {backend!r}")
    return backend


def _backend(name: str) -> tuple[SimpleNamespace, SimpleNamespace, Any]:
    """(array operations, the arm's math operations, numpy float64 -> backend array) of a backend."""
    if name == "numpy":
        return NUMPY_ARRAY_OPS, NUMPY_OPS, np.asarray
    import torch

    from .arm_torch import TORCH_OPS

    return torch_array_ops(), TORCH_OPS, torch.as_tensor


def _arm_point_terms(p: ArmParams, x: Any, xp: SimpleNamespace, ops: SimpleNamespace):
    """Elbow and end-effector positions, Jacobians (B, 2, 2) and J̇ q̇ (B, 2) of one arm."""
    q1, q2, qd1, qd2 = (x[:, i] for i in range(4))
    l1 = p.link_lengths[0]
    t1 = q1 + p.base_angle
    ex, ey, px, py = kinematics(p, q1, q2, ops)
    zero = xp.zeros_like(q1)
    s1, c1 = ops.sin(t1), ops.cos(t1)
    j_elbow = xp.stack([xp.stack([-l1 * s1, zero], -1), xp.stack([l1 * c1, zero], -1)], -2)
    jd_elbow = xp.stack([-l1 * c1 * qd1 * qd1, -l1 * s1 * qd1 * qd1], -1)
    j11, j12, j21, j22 = ee_jacobian(p, q1, q2, ops)
    j_ee = xp.stack([xp.stack([j11, j12], -1), xp.stack([j21, j22], -1)], -2)
    jd_ee = xp.stack(ee_jacobian_dot_qd(p, q1, q2, qd1, qd2, ops), -1)
    base = xp.broadcast_to(xp.constant(p.base, x), (x.shape[0], 2))
    return base, xp.stack([ex, ey], -1), xp.stack([px, py], -1), j_elbow, jd_elbow, j_ee, jd_ee


def _witness_jacobians(terms, w: Any, xp: SimpleNamespace):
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
    return xp.stack([j0, j1], 1), xp.stack([jd0, jd1], 1)


def _link_vectors(terms, qd: Any, xp: SimpleNamespace) -> tuple[Any, Any]:
    """Link direction vectors e (B, 2, 2) and their rates ė (B, 2, 2) of one arm."""
    base, elbow, ee, je, _, jp, _ = terms
    ve, vp = (je @ qd[..., None])[..., 0], (jp @ qd[..., None])[..., 0]
    return xp.stack([elbow - base, ee - elbow], 1), xp.stack([ve, vp - ve], 1)


def _witness_motion_term(rt, ot, qd_r, qd_o, sd, v, d, xp: SimpleNamespace) -> Any:
    """The part of d̈ due to the witness points sliding along their links (ṡ, ṫ ≠ 0).

    Interior witness parameters satisfy r·e_p = 0 (s) and r·e_h = 0 (t); differentiating these
    optimality conditions in time gives ṡ, ṫ (state-only, no u). Then
    d̈ gains (I − n nᵀ)(e_p ṡ − e_h ṫ)·v / d + n·(ė_p ṡ − ė_h ṫ), n = `sd.normal`. Zero where s, t sit at ends.
    """
    n = sd.normal
    ep, epd = _link_vectors(rt, qd_r, xp)
    eh, ehd = _link_vectors(ot, qd_o, xp)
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
    det_ok = abs(det) > 1e-9 * app * ahh
    det_s = xp.where(det_ok, det, xp.ones_like(det))
    sd2 = xp.where(det_ok, (ahh * bp - aph * bh) / det_s, xp.zeros_like(det))
    td2 = xp.where(det_ok, (aph * bp - app * bh) / det_s, xp.zeros_like(det))
    sdot = xp.where(s_in & t_in, sd2, xp.where(s_in, -bp / xp.clamp_min(app, 1e-12), xp.zeros_like(bp)))
    tdot = xp.where(s_in & t_in, td2, xp.where(t_in, bh / xp.clamp_min(ahh, 1e-12), xp.zeros_like(bh)))
    slide = ep * sdot[..., None] - eh * tdot[..., None]
    slide_perp = slide - n * dot(n, slide)[..., None]
    return dot(slide_perp, v) / d + dot(n, epd * sdot[..., None] - ehd * tdot[..., None])


def _affine_acceleration(p: ArmParams, x: Any, xp: SimpleNamespace, ops: SimpleNamespace) -> tuple[Any, Any]:
    """The arm's joint accelerations q̈ = a0 + Minv u, affine in u (from the one arm definition):
    a0 (B, 2) and Minv (B, 2, 2), column j the response to unit torque j."""
    q1, q2, qd1, qd2 = (x[:, i] for i in range(4))
    z, o = xp.zeros_like(q1), xp.ones_like(q1)
    a0 = xp.stack(forward_dynamics(p, q2, qd1, qd2, z, z, ops), -1)
    m1 = xp.stack(forward_dynamics(p, q2, qd1, qd2, o, z, ops), -1) - a0
    m2 = xp.stack(forward_dynamics(p, q2, qd1, qd2, z, o, ops), -1) - a0
    return a0, xp.stack([m1, m2], -1)


class CapsulePairIndex:
    """SSA safety index φ = D² − d² − k ḋ for the 4 link pairs of a controlled arm and an obstacle arm.

    `evaluate(x_robot, x_obstacle)` takes joint states (q1, q2, q̇1, q̇2) of both arms, (B, 4) each,
    and returns `IndexTerms` (numpy) for all pairs at once. `backend`: "numpy" (float64, no torch)
    or "torch" (imported on first use); see the module docstring for the derivation and how the two differ.
    """

    def __init__(
        self,
        robot: ArmParams,
        obstacle: ArmParams,
        d_min: float,
        k: float,
        witness_motion: bool = True,
        min_distance: float = 1e-6,
        backend: str = "numpy",
    ):
        self.backend = check_backend(backend)
        self.robot, self.obstacle = robot, obstacle
        self.witness_motion = witness_motion
        self.d_min, self.k = float(d_min), float(k)
        self.safe_distance = self.d_min + robot.link_radius + obstacle.link_radius  # D, centre-line
        self.min_distance = min_distance  # guards 1/d where the centre lines touch (deep collision)

    def evaluate(self, x_robot, x_obstacle) -> IndexTerms:
        xp, ops, from_numpy = _backend(self.backend)
        xr = from_numpy(np.asarray(x_robot, dtype=float))
        xo = from_numpy(np.asarray(x_obstacle, dtype=float))
        b = xr.shape[0]
        rt, ot = _arm_point_terms(self.robot, xr, xp, ops), _arm_point_terms(self.obstacle, xo, xp, ops)
        rseg = xp.stack([xp.stack([rt[0], rt[1]], 1), xp.stack([rt[1], rt[2]], 1)], 1)  # (B,2,2,2)
        oseg = xp.stack([xp.stack([ot[0], ot[1]], 1), xp.stack([ot[1], ot[2]], 1)], 1)
        rp = xp.broadcast_to(rseg[:, :, None], (b, 2, 2, 2, 2))  # (B, i_robot, j_obstacle, end, xy)
        op = xp.broadcast_to(oseg[:, None, :], (b, 2, 2, 2, 2))
        sd = segment_distance(rp[..., 0, :], rp[..., 1, :], op[..., 0, :], op[..., 1, :])
        n = sd.normal  # (B, 2, 2, 2), from the obstacle's witness point to the robot's
        d = xp.clamp_min(sd.distance, self.min_distance)

        jr, jdr = _witness_jacobians(rt, sd.s, xp)  # (B, i, j, 2, 2), (B, i, j, 2)
        jo, jdo = _witness_jacobians(ot, xp.swap12(sd.t), xp)  # indexed (B, j, i, ...)
        jo, jdo = xp.swap12(jo), xp.swap12(jdo)

        qd_r, qd_o = xr[:, 2:4], xo[:, 2:4]
        v = (jr @ qd_r[:, None, None, :, None])[..., 0] - (jo @ qd_o[:, None, None, :, None])[..., 0]
        ddot = (n * v).sum(-1)
        vperp2 = xp.clamp_min((v * v).sum(-1) - ddot * ddot, 0)

        a0, minv = _affine_acceleration(self.robot, xr, xp, ops)
        acc_drift = (jr @ a0[:, None, None, :, None])[..., 0] + jdr - jdo  # p̈ − ḧ at u = 0
        dd_drift = (n * acc_drift).sum(-1) + vperp2 / d
        if self.witness_motion:
            dd_drift = dd_drift + _witness_motion_term(rt, ot, qd_r, qd_o, sd, v, d, xp)
        big_d = self.safe_distance
        phi = big_d**2 - d * d - self.k * ddot
        lf = -2 * d * ddot - self.k * dd_drift
        lg = -self.k * (n[..., None, :] @ jr @ minv[:, None, None])[..., 0, :]  # (B, i, j, 2)
        flat = lambda a: xp.to_numpy(a.reshape(b, N_PAIRS, *a.shape[3:]))  # noqa: E731
        return IndexTerms(flat(phi), flat(lf), flat(lg), flat(sd.distance), flat(ddot), flat(sd.s), flat(sd.t))
