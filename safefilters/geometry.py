"""Batched segment-segment and capsule distances with witness points and gradients, exact at every scale.

Written once over an array backend and evaluated on what it is given: numpy arrays (float64, no torch
needed) or torch tensors (autograd through the distance, for simulation and training; torch is
imported only when a tensor arrives).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

__all__ = [
    "SegmentDistance",
    "segment_distance",
    "capsule_distance",
    "array_ops",
    "torch_array_ops",
    "NUMPY_ARRAY_OPS",
    "POINT_LENGTH2",
    "PARALLEL_SIN2",
]

POINT_LENGTH2 = 1e-200  # m²: a segment shorter than 1e-100 m is a point (keeps 1/length² and its gradient finite)
PARALLEL_SIN2 = 1e-30  # sin² of the angle below which lines count as parallel (the interior candidate is skipped)


def _take_min(values: np.ndarray, keys: np.ndarray) -> np.ndarray:
    best = keys.argmin(-1)[..., None]
    return np.take_along_axis(values, best, -1)[..., 0]


# The array operations the generic geometry (and `safefilters.ssa_index`) needs, for numpy.
# `take_min(values, keys)`: values at the argmin of keys along the last axis.
NUMPY_ARRAY_OPS = SimpleNamespace(
    name="numpy",
    where=np.where,
    clip=np.clip,
    clamp_min=np.maximum,
    stack=np.stack,
    norm=lambda a: np.linalg.norm(a, axis=-1),
    cross3=lambda a, b: np.cross(a, b, axis=-1),
    detach=lambda a: a,
    take_min=_take_min,
    zeros_like=np.zeros_like,
    ones_like=np.ones_like,
    swap12=lambda a: a.swapaxes(1, 2),
    broadcast_to=np.broadcast_to,
    constant=lambda values, like: np.asarray(values, dtype=like.dtype),
    to_numpy=np.asarray,
)
_TORCH_ARRAY_OPS: SimpleNamespace | None = None


def torch_array_ops() -> SimpleNamespace:
    """The same operations for torch tensors (built on first use, so that numpy users never import torch)."""
    global _TORCH_ARRAY_OPS
    if _TORCH_ARRAY_OPS is None:
        import torch

        def take_min(values, keys):
            return values.gather(-1, keys.argmin(-1, keepdim=True)).squeeze(-1)

        _TORCH_ARRAY_OPS = SimpleNamespace(
            name="torch",
            where=torch.where,
            clip=torch.clamp,
            clamp_min=lambda a, low: a.clamp(min=low),
            stack=torch.stack,
            norm=lambda a: a.norm(dim=-1),
            cross3=lambda a, b: torch.linalg.cross(a, b, dim=-1),
            detach=lambda a: a.detach(),
            take_min=take_min,
            zeros_like=torch.zeros_like,
            ones_like=torch.ones_like,
            swap12=lambda a: a.transpose(1, 2),
            broadcast_to=lambda a, shape: a.expand(*shape),
            constant=lambda values, like: torch.tensor(values, dtype=like.dtype),
            to_numpy=lambda a: a.numpy(),
        )
    return _TORCH_ARRAY_OPS


def array_ops(like: Any) -> SimpleNamespace:
    """The backend of `like`: torch's operations for a torch tensor, numpy's for anything else."""
    return torch_array_ops() if type(like).__module__.split(".")[0] == "torch" else NUMPY_ARRAY_OPS


@dataclass
class SegmentDistance:
    """Closest points between segments P(s) = p0 + s(p1 - p0) and Q(t) = q0 + t(q1 - q0).

    Arrays of the backend the distance was computed with (numpy arrays or torch tensors)."""

    distance: Any  # (...,) Euclidean distance between the witness points
    s: Any  # (...,) parameter of the witness point on P, in [0, 1]
    t: Any  # (...,) parameter of the witness point on Q, in [0, 1]
    point_p: Any  # (..., D) witness point on P
    point_q: Any  # (..., D) witness point on Q

    @property
    def normal(self) -> Any:
        """Unit vector from the witness point on Q to the one on P (arbitrary where they coincide)."""
        ops = array_ops(self.point_p)
        diff = self.point_p - self.point_q
        norm = ops.norm(diff)[..., None]
        fallback = ops.zeros_like(diff)
        fallback[..., 0] = 1.0
        return ops.where(norm > 1e-12, diff / ops.clamp_min(norm, 1e-12), fallback)

    def gradients(self) -> tuple[Any, Any, Any, Any]:
        """d distance / d (p0, p1, q0, q1), each (..., D), by the envelope theorem.

        Valid wherever the witness points are unique and distinct (non-parallel segments, d > 0).
        """
        n = self.normal
        s, t = self.s[..., None], self.t[..., None]
        return (1 - s) * n, s * n, -(1 - t) * n, -t * n


def _dot(a: Any, b: Any) -> Any:
    return (a * b).sum(-1)


def _cross(a: Any, b: Any, ops: SimpleNamespace) -> Any:
    """a × b: a scalar (...,) in 2-D, a vector (..., 3) in 3-D."""
    if a.shape[-1] == 2:
        return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return ops.cross3(a, b)


def _project(x: Any, origin: Any, direction: Any, length2: Any, ops: SimpleNamespace) -> Any:
    """Parameter in [0, 1] of the point of segment origin + t·direction closest to x (0 on a point segment)."""
    num = _dot(x - origin, direction)
    nonzero = length2 > POINT_LENGTH2
    return ops.clip(ops.where(nonzero, num / ops.where(nonzero, length2, ops.ones_like(length2)), 0.0), 0, 1)


def segment_distance(p0: Any, p1: Any, q0: Any, q1: Any) -> SegmentDistance:
    """Closest points of two batches of segments, exact to rounding at every scale and angle.

    The distance over (s, t) in [0, 1]² is convex, so its minimum lies at the lines' interior critical
    point (non-parallel lines only) or on the square's boundary, where it is a point-to-segment
    distance. All five candidates are evaluated and the closest taken: no absolute floor
    (parallel and collinear segments are the boundary candidates' case), and every candidate is a
    real point pair, so near-degenerate arithmetic can only lose to a better one. Lines within
    sin θ < 1e-15 of parallel skip the critical point: it is at most |P| sin θ closer than the best
    boundary candidate there.
    The critical point uses cross products (relative error ε / sin θ rather than the Gram form's
    ε / sin² θ). Inputs (..., D) with D = 2 or 3, numpy arrays or torch tensors (all four alike);
    point segments are allowed. With torch, the distance's autograd gradient is the envelope-theorem
    one (witness parameters held fixed), finite everywhere.
    """
    ops = array_ops(p0)
    if ops is NUMPY_ARRAY_OPS:
        p0, p1, q0, q1 = (np.asarray(a, dtype=float) for a in (p0, p1, q0, q1))
    dim = p0.shape[-1]
    if dim not in (2, 3):
        raise ValueError(f"segment_distance takes points of dimension 2 or 3, got {dim}")
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e = _dot(d1, d1), _dot(d2, d2)
    n = _cross(d1, d2, ops)
    n2 = n * n if dim == 2 else _dot(n, n)
    crossing = n2 > PARALLEL_SIN2 * a * e  # relative: scale-free; parallel lines are the boundary candidates' case
    m1 = _cross(d2, r, ops)  # s* = n·(d2 × r) / |n|² (the lines' closest point on P)
    s_star = ops.where(crossing, (n * m1 if dim == 2 else _dot(n, m1)) / ops.where(crossing, n2, 1.0), 0.0)
    s_star = ops.clip(s_star, 0, 1)
    # its partner is P(s*) projected onto Q, not t* from its own formula: the two formulas' errors
    # (ε / sin θ each, along nearly the same line) would not cancel, the projection's error is ⟂ to Q
    t_star = _project(p0 + s_star[..., None] * d1, q0, d2, e, ops)
    zero, one = ops.zeros_like(a), ops.ones_like(a)
    # candidates (every one a real point pair, so none can undercut the true distance):
    # the critical point, p0 -> Q, p1 -> Q, q0 -> P, q1 -> P
    s_c = ops.stack([s_star, zero, one, _project(q0, p0, d1, a, ops), _project(q1, p0, d1, a, ops)], -1)
    t_c = ops.stack([t_star, _project(p0, q0, d2, e, ops), _project(p1, q0, d2, e, ops), zero, one], -1)
    gap = p0[..., None, :] + s_c[..., None] * d1[..., None, :] - q0[..., None, :] - t_c[..., None] * d2[..., None, :]
    sq = ops.detach(_dot(gap, gap))
    s, t = ops.take_min(s_c, sq), ops.take_min(t_c, sq)
    cp = p0 + s[..., None] * d1
    cq = q0 + t[..., None] * d2
    # the distance's gradient at fixed witness parameters (the envelope theorem: exact, and finite even
    # where s, t jump, e.g. near parallel); the witness points keep the parameters' own derivatives
    ds, dt = ops.detach(s)[..., None], ops.detach(t)[..., None]
    distance = ops.norm(p0 + ds * d1 - q0 - dt * d2)
    return SegmentDistance(distance, s, t, cp, cq)


def capsule_distance(p0: Any, p1: Any, radius_p: float, q0: Any, q1: Any, radius_q: float) -> Any:
    """Signed distance between two capsules: segment distance minus both radii (< 0: overlap)."""
    return segment_distance(p0, p1, q0, q1).distance - radius_p - radius_q
