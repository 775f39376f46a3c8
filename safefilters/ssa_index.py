"""The SSA safety index of capsule pairs between a controlled two-link arm and a measured obstacle arm.

For every link pair (robot link i, obstacle link j; pair index 2 i + j)

    φ = D² − d² − k ḋ,      D = d_min + r_robot + r_obstacle,

with `d` the distance between the links' centre-line segments (so `d − r_robot − r_obstacle` is
the capsule clearance and `d_min` the clearance the index keeps), and its Lie derivatives
`φ̇ = L_f φ + L_g φ · u`, batched in torch for a whole batch at once. The index is a monitor: it
knows nothing of the QP that uses it (`safefilters.qp`).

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
derivative of φ along the dynamics (tests check both forms against finite differences).

The obstacle's joint accelerations are taken as zero (its torques are unknown); its points keep
the centripetal acceleration J̇ q̇ of an arm coasting at constant joint speed, which is exact
kinematics for that assumption and costs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .arm import TORCH_OPS, ArmParams, ee_jacobian, ee_jacobian_dot_qd, forward_dynamics, kinematics
from .geometry import segment_distance

Tensor = torch.Tensor
N_PAIRS = 4  # robot link i (0: base-elbow, 1: elbow-end effector) x obstacle link j; pair index 2 i + j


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

    def __init__(
        self,
        robot: ArmParams,
        obstacle: ArmParams,
        d_min: float,
        k: float,
        witness_motion: bool = True,
        min_distance: float = 1e-6,
    ):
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
