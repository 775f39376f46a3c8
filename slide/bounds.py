"""The inferred human control bound (paper Eq. 3 and 4), batched.

For each predicted mode θ the δ-likely torques at each step and joint are taken as the interval
mean ± z·std of the mode's diagonal Gaussian (z = 2 by default: the central 95.4 % of each
component; δ is the density of a component at two standard deviations from its mean). Eq. 3 takes
the time-wise minimum and maximum of those intervals over the horizon; Eq. 4 unites the modes whose
weight is at least ε (the likeliest mode is always kept, so the set is never empty) — as a hull per
joint, since a box is what the adversary's action is projected into — and the result is clipped to
the human's physical torque box.
"""

from __future__ import annotations

import torch

Tensor = torch.Tensor


def control_bound_from_torques(
    logits: Tensor,
    mean: Tensor,
    std: Tensor,
    low: Tensor,
    high: Tensor,
    z: float = 2.0,
    epsilon: float = 0.05,
    time_dim: int = 2,
) -> tuple[Tensor, Tensor]:
    """logits (B, M); torque mean and std (B, M, H, J) -> bound (low, high), each (B, J).

    `time_dim=-1` takes mean and std laid out (B, M, J, H) instead."""
    lo = torch.sub(mean, std, alpha=z).amin(dim=time_dim)  # (B, M, J): Eq. 3, time-wise min
    hi = torch.add(mean, std, alpha=z).amax(dim=time_dim)
    w = torch.softmax(logits, dim=-1)
    keep = w >= epsilon
    keep |= torch.nn.functional.one_hot(logits.argmax(-1), logits.shape[-1]).bool()
    inf = torch.tensor(float("inf"), dtype=lo.dtype)
    lo = torch.where(keep[..., None], lo, inf).amin(dim=1)  # Eq. 4: union (hull) over kept modes
    hi = torch.where(keep[..., None], hi, -inf).amax(dim=1)
    low, high = low.to(lo.dtype), high.to(lo.dtype)
    lo = torch.minimum(torch.maximum(lo, low), high)
    hi = torch.minimum(torch.maximum(hi, low), high)
    return lo, hi


def control_bound(gmm, low: Tensor, high: Tensor, z: float = 2.0, epsilon: float = 0.05) -> tuple[Tensor, Tensor]:
    """The bound (low, high), each (B, 2), from a predictor's GMM (a `slide.predictors.GMM`: logits,
    torques, torque_std; see `BehaviorPredictor.bound`
    for the faster path straight from features)."""
    return control_bound_from_torques(gmm.logits, gmm.torques, gmm.torque_std, low, high, z, epsilon)


def bound_size(low: Tensor, high: Tensor) -> Tensor:
    """Width per joint (B, J); the paper's Table III averages it."""
    return high - low
