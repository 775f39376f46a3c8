"""Segment distance against an independent dense-sampling + ternary-search reference, and gradients by finite differences."""
import numpy as np
import torch

from safefilters.geometry import capsule_distance, segment_distance


def point_segment(p, a, b):
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-300), 0, 1)
    return np.linalg.norm(p - (a + t * ab))


def reference_distance(p0, p1, q0, q1):
    """Dense sampling of s, then ternary search (f(s) = dist(P(s), Q) is convex in s)."""
    f = lambda s: point_segment(p0 + s * (p1 - p0), q0, q1)
    grid = np.linspace(0, 1, 2001)
    k = int(np.argmin([f(s) for s in grid]))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, 2000)]
    for _ in range(100):
        m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        lo, hi = (lo, m2) if f(m1) < f(m2) else (m1, hi)
    return f(0.5 * (lo + hi))


def random_segments(n, dim, rng):
    return [rng.uniform(-1, 1, (n, dim)) for _ in range(4)]


def test_matches_dense_sampling_reference():
    rng = np.random.default_rng(0)
    for dim in (2, 3):
        segs = random_segments(60, dim, rng)
        # include touching, parallel and degenerate cases
        segs[2][0], segs[3][0] = segs[0][0] + 0.1, segs[1][0] + 0.1  # parallel
        segs[1][1] = segs[0][1]  # P is a point
        segs[2][2], segs[3][2] = segs[0][2], segs[1][2]  # identical segments
        res = segment_distance(*(torch.from_numpy(s) for s in segs))
        for i in range(60):
            ref = reference_distance(*(s[i] for s in segs))
            assert abs(res.distance[i].item() - ref) < 1e-6, (i, res.distance[i].item(), ref)


def test_witness_points_lie_on_segments_and_realise_distance():
    rng = np.random.default_rng(1)
    p0, p1, q0, q1 = (torch.from_numpy(s) for s in random_segments(100, 2, rng))
    r = segment_distance(p0, p1, q0, q1)
    assert ((r.s >= 0) & (r.s <= 1) & (r.t >= 0) & (r.t <= 1)).all()
    np.testing.assert_allclose(r.point_p.numpy(), (p0 + r.s[:, None] * (p1 - p0)).numpy(), atol=1e-12)
    np.testing.assert_allclose(r.distance.numpy(), (r.point_p - r.point_q).norm(dim=-1).numpy(), atol=1e-12)


def test_gradients_match_finite_differences():
    rng = np.random.default_rng(2)
    segs = [torch.from_numpy(s) for s in random_segments(40, 2, rng)]
    r = segment_distance(*segs)
    grads = r.gradients()
    h = 1e-7
    for which in range(4):
        for axis in range(2):
            plus = [s.clone() for s in segs]
            minus = [s.clone() for s in segs]
            plus[which][:, axis] += h
            minus[which][:, axis] -= h
            fd = (segment_distance(*plus).distance - segment_distance(*minus).distance) / (2 * h)
            ok = r.distance > 1e-3  # gradient defined where the segments do not touch
            np.testing.assert_allclose(grads[which][ok, axis].numpy(), fd[ok].numpy(), atol=1e-5)


def test_capsule_distance_subtracts_radii():
    a = torch.tensor([[0.0, 0.0]], dtype=torch.float64)
    b = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
    c = torch.tensor([[0.5, 0.3]], dtype=torch.float64)
    d = torch.tensor([[0.5, 1.0]], dtype=torch.float64)
    assert abs(capsule_distance(a, b, 0.1, c, d, 0.05).item() - 0.15) < 1e-12
