"""Batched segment-segment and capsule distances with witness points and gradients, exact at every scale."""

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


def _dot(a: Tensor, b: Tensor) -> Tensor:
    return (a * b).sum(-1)


def _cross(a: Tensor, b: Tensor) -> Tensor:
    """a × b: a scalar (...,) in 2-D, a vector (..., 3) in 3-D."""
    if a.shape[-1] == 2:
        return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return torch.linalg.cross(a, b, dim=-1)


POINT_LENGTH2 = 1e-200  # m²: a segment shorter than 1e-100 m is a point (keeps 1/length² and its gradient finite)
PARALLEL_SIN2 = 1e-30  # sin² of the angle below which lines count as parallel (the interior candidate is skipped)


def _project(x: Tensor, origin: Tensor, direction: Tensor, length2: Tensor) -> Tensor:
    """Parameter in [0, 1] of the point of segment origin + t·direction closest to x (0 on a point segment)."""
    num = _dot(x - origin, direction)
    nonzero = length2 > POINT_LENGTH2
    return torch.where(nonzero, num / torch.where(nonzero, length2, torch.ones_like(length2)), 0.0).clamp(0, 1)


def segment_distance(p0: Tensor, p1: Tensor, q0: Tensor, q1: Tensor) -> SegmentDistance:
    """Closest points of two batches of segments, exact to rounding at every scale and angle.

    The distance over (s, t) in [0, 1]² is convex, so its minimum lies at the lines' interior critical
    point (non-parallel lines only) or on the square's boundary, where it is a point-to-segment
    distance. All five candidates are evaluated and the closest taken: no absolute floor
    (parallel and collinear segments are the boundary candidates' case), and every candidate is a
    real point pair, so near-degenerate arithmetic can only lose to a better one. Lines within
    sin θ < 1e-15 of parallel skip the critical point: it is at most |P| sin θ closer than the best
    boundary candidate there.
    The critical point uses cross products (relative error ε / sin θ rather than the Gram form's
    ε / sin² θ). Inputs (..., D) with D = 2 or 3; point segments are allowed. The distance's autograd
    gradient is the envelope-theorem one (witness parameters held fixed), finite everywhere.
    """
    dim = p0.shape[-1]
    if dim not in (2, 3):
        raise ValueError(f"segment_distance takes points of dimension 2 or 3, got {dim}")
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e = _dot(d1, d1), _dot(d2, d2)
    n = _cross(d1, d2)
    n2 = n * n if dim == 2 else _dot(n, n)
    crossing = n2 > PARALLEL_SIN2 * a * e  # relative: scale-free; parallel lines are the boundary candidates' case
    m1 = _cross(d2, r)  # s* = n·(d2 × r) / |n|² (the lines' closest point on P)
    s_star = torch.where(crossing, (n * m1 if dim == 2 else _dot(n, m1)) / torch.where(crossing, n2, 1.0), 0.0)
    s_star = s_star.clamp(0, 1)
    # its partner is P(s*) projected onto Q, not t* from its own formula: the two formulas' errors
    # (ε / sin θ each, along nearly the same line) would not cancel, the projection's error is ⟂ to Q
    t_star = _project(p0 + s_star.unsqueeze(-1) * d1, q0, d2, e)
    zero, one = torch.zeros_like(a), torch.ones_like(a)
    # candidates (every one a real point pair, so none can undercut the true distance):
    # the critical point, p0 -> Q, p1 -> Q, q0 -> P, q1 -> P
    s_c = torch.stack([s_star, zero, one, _project(q0, p0, d1, a), _project(q1, p0, d1, a)], -1)
    t_c = torch.stack([t_star, _project(p0, q0, d2, e), _project(p1, q0, d2, e), zero, one], -1)
    gap = (
        p0.unsqueeze(-2)
        + s_c.unsqueeze(-1) * d1.unsqueeze(-2)
        - q0.unsqueeze(-2)
        - t_c.unsqueeze(-1) * d2.unsqueeze(-2)
    )
    sq = _dot(gap, gap).detach()
    best = sq.argmin(-1, keepdim=True)
    s, t = s_c.gather(-1, best).squeeze(-1), t_c.gather(-1, best).squeeze(-1)
    cp = p0 + s.unsqueeze(-1) * d1
    cq = q0 + t.unsqueeze(-1) * d2
    # the distance's gradient at fixed witness parameters (the envelope theorem: exact, and finite even
    # where s, t jump, e.g. near parallel); the witness points keep the parameters' own derivatives
    ds, dt = s.detach().unsqueeze(-1), t.detach().unsqueeze(-1)
    distance = (p0 + ds * d1 - q0 - dt * d2).norm(dim=-1)
    return SegmentDistance(distance, s, t, cp, cq)


def capsule_distance(p0: Tensor, p1: Tensor, radius_p: float, q0: Tensor, q1: Tensor, radius_q: float) -> Tensor:
    """Signed distance between two capsules: segment distance minus both radii (< 0: overlap)."""
    return segment_distance(p0, p1, q0, q1).distance - radius_p - radius_q
