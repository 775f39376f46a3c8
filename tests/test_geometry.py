"""Segment distance against an independent dense-sampling + ternary-search reference, and gradients by finite
differences."""

import numpy as np
import torch

from safefilters.geometry import capsule_distance, segment_distance


def point_segment(p, a, b):
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-300), 0, 1)
    return np.linalg.norm(p - (a + t * ab))


def reference_distance(p0, p1, q0, q1):
    """Dense sampling of s, then ternary search (f(s) = dist(P(s), Q) is convex in s)."""

    def f(s):
        return point_segment(p0 + s * (p1 - p0), q0, q1)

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


# --- exactness at every scale and angle (issue 32) ----------------------------------------------


def reference_distance_golden(p0, p1, q0, q1):
    """Brute force: f(s) = dist(P(s), Q) is convex; a dense grid, then golden-section search, float64."""

    def f(s):
        pts = p0 + np.multiply.outer(np.atleast_1d(s), p1 - p0)
        ab = q1 - q0
        ab2 = ab @ ab
        t = np.clip((pts - q0) @ ab / ab2, 0, 1) if ab2 > 0 else np.zeros(len(pts))
        return np.linalg.norm(pts - (q0 + t[:, None] * ab), axis=-1)

    grid = np.linspace(0, 1, 4001)
    k = int(np.argmin(f(grid)))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, 4000)]
    g = (np.sqrt(5) - 1) / 2
    for _ in range(200):
        m1, m2 = hi - g * (hi - lo), lo + g * (hi - lo)
        lo, hi = (lo, m2) if f(m1)[0] < f(m2)[0] else (m1, hi)
    return float(min(f(np.array([lo, hi, 0.5 * (lo + hi)])).min(), f(grid).min()))


def reference_distance_exact(p0, p1, q0, q1):
    """Exact rational arithmetic (fractions) on the float inputs; only the final sqrt rounds.

    The minimum of |P(s) − Q(t)|² over [0, 1]² is the unconstrained one (2 x 2 normal equations) when
    that lies inside, else on an edge, where it is a point-segment distance; all in exact rationals.
    """
    from fractions import Fraction as Fr

    p0, p1, q0, q1 = ([Fr(float(c)) for c in v] for v in (p0, p1, q0, q1))
    sub = lambda x, y: [a - b for a, b in zip(x, y)]  # noqa: E731
    dot = lambda x, y: sum(a * b for a, b in zip(x, y))  # noqa: E731
    d1, d2, r = sub(p1, p0), sub(q1, q0), sub(p0, q0)

    def sq(s, t):
        gap = [r[i] + s * d1[i] - t * d2[i] for i in range(len(r))]
        return dot(gap, gap)

    def clamp01(x):
        return min(max(x, Fr(0)), Fr(1))

    a, e, b, c, f = dot(d1, d1), dot(d2, d2), dot(d1, d2), dot(d1, r), dot(d2, r)
    cands = []
    for s in (Fr(0), Fr(1)):
        cands.append(sq(s, clamp01((b * s + f) / e) if e else Fr(0)))
    for t in (Fr(0), Fr(1)):
        cands.append(sq(clamp01((b * t - c) / a) if a else Fr(0), t))
    det = a * e - b * b
    if det != 0:
        s, t = (b * f - c * e) / det, (a * f - b * c) / det
        if 0 <= s <= 1 and 0 <= t <= 1:
            cands.append(sq(s, t))
    return float(min(cands)) ** 0.5


def hard_segment_cases(rng, dim):
    """Segments 1e-4 m to 2 m long, at angles from 0 (parallel) to 1 rad, crossing, touching, apart,
    overlapping collinear (on exactly representable lines too), and point segments."""
    cases = []
    for length in (1e-4, 1e-3, 1e-2, 0.3, 2.0):
        for angle in (0.0, 1e-12, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2, 1.0):
            for offset in (0.0, 1e-7, 1e-3, 0.5):
                for shift in (-0.7, 0.2, 0.5, 1.3):
                    c = rng.uniform(-1, 1, dim)
                    u = rng.normal(size=dim)
                    u /= np.linalg.norm(u)
                    v = rng.normal(size=dim)
                    v -= (v @ u) * u
                    v /= np.linalg.norm(v)
                    w = np.cos(angle) * u + np.sin(angle) * v  # angle to u, in the (u, v) plane
                    z = rng.normal(size=dim)  # off the (u, v) plane in 3-D (skew lines), in it in 2-D
                    z -= (z @ u) * u + (z @ v) * v
                    z = z / np.linalg.norm(z) if dim == 3 else v
                    l2 = length * rng.uniform(0.3, 1.5)
                    p0, p1 = c, c + length * u
                    q0 = c + shift * length * u + offset * length * v
                    cases.append((p0, p1, q0, q0 + l2 * w))  # Q starts beside P
                    mid = c + shift * length * u + offset * length * z
                    cases.append((p0, p1, mid - 0.5 * l2 * w, mid + 0.5 * l2 * w))  # Q centred across P
    for k in range(40):  # exactly collinear and exactly parallel in floating point: axis-aligned lines
        y, x0, l1, x1, l2 = 0.125 * k, -0.5, 2.0 ** -(k % 14), rng.choice([-1.0, 0.25, 0.5, 1.0]), 2.0 ** -(k % 9)
        y2 = y if k % 2 else y + 2.0 ** -(k % 20)
        e0 = np.zeros(dim)
        e0[0] = 1.0
        base = np.zeros(dim)
        base[1] = y
        base2 = np.zeros(dim)
        base2[1] = y2
        cases.append(
            (base + x0 * e0, base + (x0 + l1) * e0, base2 + (x0 + x1 * l1) * e0, base2 + (x0 + x1 * l1 + l2) * e0)
        )
    p = rng.uniform(-1, 1, dim)
    cases.append((p, p, p + 1e-4, p + 1e-4))  # two points
    cases.append((p, p, p - 1e-5, p + 1e-5))  # a point on a segment
    return cases


def test_exact_at_every_scale_and_angle_against_rational_and_brute_force_references():
    rng = np.random.default_rng(32)
    for dim in (2, 3):
        cases = hard_segment_cases(rng, dim)
        segs = [torch.from_numpy(np.array([c[k] for c in cases])) for k in range(4)]
        got = segment_distance(*segs).distance.numpy()
        exact = np.array([reference_distance_exact(*c) for c in cases])
        err = np.abs(got - exact)
        assert err.max() < 1e-9, (dim, err.max(), int(err.argmax()))
        sub = np.arange(0, len(cases), 7)  # the brute-force reference is slower: every 7th case
        brute = np.array([reference_distance_golden(*cases[i]) for i in sub])
        assert np.abs(brute - exact[sub]).max() < 1e-9  # the two references agree with each other
        assert np.abs(got[sub] - brute).max() < 1e-9


def test_autograd_gradient_is_finite_and_the_envelope_gradient_on_hard_cases():
    rng = np.random.default_rng(33)
    cases = hard_segment_cases(rng, 2)
    segs = [torch.tensor(np.array([c[k] for c in cases]), requires_grad=True) for k in range(4)]
    r = segment_distance(*segs)
    r.distance.sum().backward()
    grads = [s.grad.numpy() for s in segs]
    assert all(np.all(np.isfinite(g)) for g in grads)
    env = [g.detach().numpy() for g in r.gradients()]
    ok = r.distance.detach().numpy() > 1e-6  # defined where they do not touch (and rounding of n is below 1e-10)
    for g, want in zip(grads, env):
        np.testing.assert_allclose(g[ok], want[ok], atol=1e-9)
    # the witness parameters keep their own derivatives, finite too
    s_grad = torch.autograd.grad(r.s.sum() + r.t.sum(), segs, allow_unused=True)
    assert all(g is None or torch.isfinite(g).all() for g in s_grad)


def test_rejects_unsupported_dimension():
    import pytest

    x = torch.zeros(3, 4, dtype=torch.float64)
    with pytest.raises(ValueError, match="dimension 2 or 3"):
        segment_distance(x, x, x, x)
