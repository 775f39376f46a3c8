"""Split-conformal calibration of the inferred human control bound (paper Eq. 3-4).

The paper's bound takes z = 2 standard deviations per mode and step and unites the modes of weight
>= ε. Nothing says how often the human's next-second torques then lie inside it. Here a user asks
for coverage 1 − α and gets a z* with a finite-sample guarantee on exchangeable held-out data:

- score of a prediction point i: s_i = the smallest z >= 0 at which the bound (mode-weight
  threshold fixed) contains ALL of its next-second torques (both joints, all H steps). For a fixed
  set of kept modes the bound's low end falls and its high end rises with z, so "contains" is
  monotone in z and s_i is well defined. It has a closed form (`conformity_scores`): the low end
  contains min_t y_j as soon as some (mode, step) has mu − z·σ <= min_t y_j, i.e. z >=
  min_{m,t} (mu − min_t y_j)/σ; likewise the high end. (`bisection_scores` finds the same number
  by bisection on the predictor's own `bound`, as the independent check the tests use.)
- z* = the ⌈(n+1)(1−α)⌉-th smallest of n calibration scores (infinite when that exceeds n: then
  only the whole box is guaranteed). For a test point exchangeable with the calibration points,
  P(s_test <= z*) >= 1 − α, i.e. the z* bound covers all its torques with probability >= 1 − α.
  That holds on average over calibration sets; one calibration set can fall short by its sampling
  error (~sqrt(α(1−α)/n)). With `delta` the rank is raised so that, with probability >= 1 − delta
  over the calibration set, the coverage itself is >= 1 − α (training-conditional conformal).

Exchangeability: points of one trajectory are dependent, so calibration keeps ONE uniformly drawn
prediction point per trajectory (`one_point_per_trajectory`); a test point is any point of a new
trajectory (every step t equally likely), which is exchangeable with them. The data come from
generator seeds other than training's (seed 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch

from .bounds import control_bound_from_torques
from .predictors import BehaviorPredictor, dataset_examples

Tensor = torch.Tensor


def check_alpha(alpha: float) -> float:
    if not (isinstance(alpha, (int, float)) and 0.0 < alpha < 1.0):
        raise ValueError(f"miscoverage alpha must be a number in (0, 1), got {alpha!r}")
    return float(alpha)


@torch.no_grad()
def torque_mixture(model: BehaviorPredictor, features: Tensor, chunk: int = 8192) -> tuple[Tensor, Tensor, Tensor]:
    """(logits (P, M), torque mean, torque std (P, M, H, 2)) in N·m, in chunks (memory)."""
    outs = [model.predict(features[i : i + chunk]) for i in range(0, features.shape[0], chunk)]
    return (
        torch.cat([g.logits for g in outs]),
        torch.cat([g.torques for g in outs]),
        torch.cat([g.torque_std for g in outs]),
    )


def kept_modes(logits: Tensor, epsilon: float) -> Tensor:
    """(P, M) bool: the modes Eq. 4 unites (weight >= epsilon, and the likeliest always)."""
    keep = torch.softmax(logits, -1) >= epsilon
    return keep | torch.nn.functional.one_hot(logits.argmax(-1), logits.shape[-1]).bool()


def conformity_scores(logits: Tensor, mean: Tensor, std: Tensor, torques: Tensor, epsilon: float) -> Tensor:
    """s (P,): the smallest z >= 0 at which the bound of (logits, mean, std (P, M, H, J)) with
    mode threshold `epsilon` contains every torque of `torques` (P, H, J). Closed form (module doc)."""
    if mean.shape != std.shape or mean.shape[0] != torques.shape[0] or mean.shape[2:] != torques.shape[1:]:
        raise ValueError(f"mixture {tuple(mean.shape)} and torques {tuple(torques.shape)} do not match")
    y_lo = torques.amin(1)[:, None, None, :]  # (P, 1, 1, J)
    y_hi = torques.amax(1)[:, None, None, :]
    keep = kept_modes(logits, epsilon)[:, :, None, None]
    inf = torch.tensor(float("inf"), dtype=mean.dtype)
    need_lo = torch.where(keep, (mean - y_lo) / std, inf).flatten(1, 2).amin(1)  # (P, J)
    need_hi = torch.where(keep, (y_hi - mean) / std, inf).flatten(1, 2).amin(1)
    return torch.maximum(need_lo, need_hi).amax(-1).clamp_min(0.0)


@torch.no_grad()
def bisection_scores(
    model: BehaviorPredictor,
    features: Tensor,
    torques: Tensor,
    low: Tensor,
    high: Tensor,
    epsilon: float,
    z_max: float = 64.0,
    iters: int = 40,
) -> Tensor:
    """The same scores by bisection on `model.bound` (the deployed code path, which takes one z
    per call, so each step calls it once per distinct z): the smallest z in [0, z_max] whose bound
    contains all torques, to 1e-5 N·m (z_max where none does). An independent check of
    `conformity_scores` for tests; slow for many points."""
    lo_z = torch.zeros(features.shape[0], dtype=torch.float64)
    hi_z = torch.full_like(lo_z, z_max)
    y_lo, y_hi = torques.amin(1), torques.amax(1)

    def contains(z: Tensor) -> Tensor:
        # `bound` takes one z; scaling std by z per row gives the per-row bound at z
        out = torch.zeros_like(z, dtype=torch.bool)
        for value in torch.unique(z):
            rows = z == value
            lo, hi = model.bound(features[rows], low, high, z=float(value), epsilon=epsilon)
            out[rows] = ((lo <= y_lo[rows] + 1e-5) & (hi >= y_hi[rows] - 1e-5)).all(-1)
        return out

    ok0 = contains(lo_z)
    for _ in range(iters):
        mid = 0.5 * (lo_z + hi_z)
        ok = contains(mid)
        hi_z = torch.where(ok, mid, hi_z)
        lo_z = torch.where(ok, lo_z, mid)
    return torch.where(ok0, torch.zeros_like(hi_z), hi_z)


def conformal_rank(n: int, alpha: float, delta: float | None = None) -> int:
    """The rank k (1-based) of the calibration score used as z* (n + 1 means "none": z* = inf).

    delta None: the split-conformal rank ⌈(n+1)(1−α)⌉, whose coverage is >= 1 − α on average over
    calibration draws. delta given: the smallest k whose coverage — distributed Beta(k, n + 1 − k)
    for continuous scores — is below 1 − α with probability at most delta (training-conditional,
    "PAC" conformal: with probability >= 1 − delta over the calibration set, coverage >= 1 − α)."""
    check_alpha(alpha)
    if delta is None:
        return math.ceil((n + 1) * (1 - alpha))
    if not (isinstance(delta, (int, float)) and 0.0 < delta < 1.0):
        raise ValueError(f"confidence delta must be a number in (0, 1), got {delta!r}")
    from scipy.stats import beta

    k = torch.arange(1, n + 1, dtype=torch.float64).numpy()
    ok = beta.cdf(1 - alpha, k, n + 1 - k) <= delta
    return int(k[ok][0]) if ok.any() else n + 1


def conformal_quantile(scores: Tensor, alpha: float, delta: float | None = None) -> float:
    """z*: the `conformal_rank`-th smallest score (inf when that rank exceeds n)."""
    check_alpha(alpha)
    s = torch.as_tensor(scores, dtype=torch.float64).flatten()
    if s.numel() == 0 or not torch.isfinite(s).all():
        raise ValueError("conformal scores must be a non-empty set of finite numbers")
    n = s.numel()
    rank = conformal_rank(n, alpha, delta)
    return float("inf") if rank > n else float(torch.sort(s).values[rank - 1])


def one_point_per_trajectory(data: dict, model: BehaviorPredictor, seed: int) -> dict:
    """Examples of `data` keeping one uniformly drawn prediction point per trajectory (exchangeable)."""
    ex = dataset_examples(data, model.config)
    n = int(data["state"].shape[0])
    p = ex["features"].shape[0] // n
    pick = torch.randint(p, (n,), generator=torch.Generator().manual_seed(int(seed)))
    rows = torch.arange(n) * p + pick
    return {k: v[rows] for k, v in ex.items()}


@dataclass(frozen=True)
class BoundStats:
    """Coverage and size of one bound on one set of prediction points."""

    z: float  # the bound's z (inf: the whole torque box)
    points: int  # prediction points evaluated
    coverage: float  # share of points whose next-second torques (both joints, all steps) lie inside
    width: tuple[float, float]  # mean width per joint (N·m), as the paper's Table III

    def to_dict(self) -> dict:
        return {"z": self.z, "points": self.points, "coverage": self.coverage, "width": list(self.width)}


@torch.no_grad()
def bound_stats(
    model: BehaviorPredictor, examples: dict, z: float, low: Tensor, high: Tensor, epsilon: float | None = None
) -> BoundStats:
    """Coverage and mean width of the bound at `z` on `examples` (from `dataset_examples`)."""
    eps = model.config.bound_epsilon if epsilon is None else epsilon
    logits, mean, std = torque_mixture(model, examples["features"])
    torques = examples["targets"][..., 2:]
    scores = conformity_scores(logits, mean, std, torques, eps)
    if math.isinf(z):
        width = (high - low).double().tolist()
    else:
        lo, hi = control_bound_from_torques(logits, mean, std, low, high, z, eps)  # the deployed Eq. 3-4
        width = (hi - lo).double().mean(0).tolist()
    return BoundStats(float(z), int(scores.numel()), float((scores <= z).double().mean()), (width[0], width[1]))


@torch.no_grad()
def calibrate_z(
    model: BehaviorPredictor, calibration: dict, alpha: float, epsilon: float | None = None, delta: float | None = None
) -> tuple[float, Tensor]:
    """(z*, the calibration scores) for miscoverage `alpha` on calibration examples (`delta`: see
    `conformal_rank`)."""
    eps = model.config.bound_epsilon if epsilon is None else epsilon
    logits, mean, std = torque_mixture(model, calibration["features"])
    scores = conformity_scores(logits, mean, std, calibration["targets"][..., 2:], eps)
    return conformal_quantile(scores, alpha, delta), scores


def calibrated_copy(model: BehaviorPredictor, z: float) -> BehaviorPredictor:
    """A copy of `model` whose config carries bound_z = z (the games read `config.bound_z`).
    An infinite z (coverage not attainable from these calibration points) is refused: the bound
    would be the whole box, which is Robust-RA's game."""
    if not (math.isfinite(z) and z >= 0):
        raise ValueError(
            f"calibrated z must be finite and >= 0, got {z}; use more calibration points or a larger alpha"
        )
    out = BehaviorPredictor(replace(model.config, bound_z=float(z)))
    out.load_state_dict(model.state_dict())
    return out.eval()


def save_calibrated(model: BehaviorPredictor, z: float, path, *, record: dict, command: str) -> dict:
    """Write `calibrated_copy(model, z)` as a predictor checkpoint (slide.predictor_io format) at
    `path`, its metadata the source checkpoint's plus `metrics["conformal"] = record`; a game built
    from a folder of these (`--predictors DIR`) uses the calibrated bound."""
    from .predictor_io import save_predictor
    from .train_predictor import TrainConfig

    meta = getattr(model, "meta", None)
    if not meta:
        raise ValueError("save_calibrated needs a predictor loaded with slide.predictor_io.load_predictor (its meta)")
    out = calibrated_copy(model, z)
    return save_predictor(
        out,
        path,
        scene_config=meta["scene_config"],
        data_config=meta["data_config"],
        train_config=TrainConfig(**meta["train_config"]),
        metrics={**meta.get("metrics", {}), "conformal": record},
        command=command,
    )
