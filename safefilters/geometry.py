"""Batched segment-segment and capsule distances with witness points and gradients."""
from __future__ import annotations

from dataclasses import dataclass

import torch

Tensor = torch.Tensor


@dataclass
class SegmentDistance:
    """Closest points between segments P(s) = p0 + s(p1 - p0) and Q(t) = q0 + t(q1 - q0)."""

    distance: Tensor  # (...,) Euclidean distance between the witness points
    s: Tensor  # (...,) parameter of the witness point on P, in [0, 1]
    t: Tensor  # (...,) parameter of the witness point on Q, in [0, 1]
    point_p: Tensor  # (..., D) witness point on P
    point_q: Tensor  # (..., D) witness point on Q

    @property
    def normal(self) -> Tensor:
        """Unit vector from the witness point on Q to the one on P (arbitrary where they coincide)."""
        diff = self.point_p - self.point_q
        norm = diff.norm(dim=-1, keepdim=True)
        fallback = torch.zeros_like(diff)
        fallback[..., 0] = 1.0
        return torch.where(norm > 1e-12, diff / norm.clamp(min=1e-12), fallback)

    def gradients(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """d distance / d (p0, p1, q0, q1), each (..., D), by the envelope theorem.

        Valid wherever the witness points are unique and distinct (non-parallel segments, d > 0).
        """
        n = self.normal
        s, t = self.s.unsqueeze(-1), self.t.unsqueeze(-1)
        return (1 - s) * n, s * n, -(1 - t) * n, -t * n


def segment_distance(p0: Tensor, p1: Tensor, q0: Tensor, q1: Tensor, eps: float = 1e-12) -> SegmentDistance:
    """Closest points of two batches of segments (Ericson, Real-Time Collision Detection, 5.1.9).

    All inputs (..., D) with matching leading shapes; degenerate (point) segments are allowed.
    """
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = (d1 * d1).sum(-1)
    e = (d2 * d2).sum(-1)
    f = (d2 * r).sum(-1)
    c = (d1 * r).sum(-1)
    b = (d1 * d2).sum(-1)
    denom = a * e - b * b
    a_safe, e_safe = a.clamp(min=eps), e.clamp(min=eps)

    # closest point on the infinite lines, clamped to P; parallel lines: pick s = 0
    s = torch.where(denom > eps * a_safe * e_safe, ((b * f - c * e) / denom.clamp(min=eps)).clamp(0, 1),
                    torch.zeros_like(a))
    t = (b * s + f) / e_safe
    # t outside [0, 1]: clamp t and recompute s for the clamped t
    s = torch.where(t < 0, (-c / a_safe).clamp(0, 1), torch.where(t > 1, ((b - c) / a_safe).clamp(0, 1), s))
    t = t.clamp(0, 1)
    # degenerate segments
    s = torch.where(a <= eps, torch.zeros_like(s), s)
    t = torch.where(e <= eps, torch.zeros_like(t), t)
    s = torch.where((a > eps) & (e <= eps), (-c / a_safe).clamp(0, 1), s)
    t = torch.where((e > eps) & (a <= eps), (f / e_safe).clamp(0, 1), t)

    cp = p0 + s.unsqueeze(-1) * d1
    cq = q0 + t.unsqueeze(-1) * d2
    return SegmentDistance((cp - cq).norm(dim=-1), s, t, cp, cq)


def capsule_distance(p0: Tensor, p1: Tensor, radius_p: float, q0: Tensor, q1: Tensor, radius_q: float) -> Tensor:
    """Signed distance between two capsules: segment distance minus both radii (< 0: overlap)."""
    return segment_distance(p0, p1, q0, q1).distance - radius_p - radius_q
