"""Uncertainty of closed-loop results over their trials: 95% intervals a reader can trust.

Rates (collision, completion, timeout) get Wilson score intervals (closed form; sensible at 0 or n
events, unlike the normal approximation). The mean completion time gets a percentile bootstrap
interval over the completed trials (`comparisons.reports.sweep_report.bootstrap_ci`: seeded, so a report
is reproducible). Two methods run on the same trials (same seed: the same starts and human noise)
are compared pair by pair: the per-trial difference in collision (A minus B, -1, 0 or 1) and in
completion time on the trials both complete, each with a paired bootstrap interval (the trials are
resampled, both methods' outcomes together).
"""

from __future__ import annotations

import math

import numpy as np

from comparisons.evaluate import Outcomes
from comparisons.reports.sweep_report import BOOT_SEED, N_RESAMPLES, bootstrap_ci
from safefilters.interface import check_number

__all__ = [
    "LEVEL",
    "RATE_METHOD",
    "wilson_interval",
    "outcome_intervals",
    "table_intervals",
    "paired_difference",
    "parse_pairs",
    "paired_lines",
    "intervals_record",
    "interval_settings",
]

LEVEL = 0.95
RATE_METHOD = "wilson"
_RATES = ("collision_rate", "completion_rate", "timeout_rate")


def wilson_interval(successes, n, level: float = LEVEL) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval of a binomial proportion, elementwise over arrays of `successes` and
    trial counts `n` (broadcast): (p + z²/2n ± z·sqrt(p(1-p)/n + z²/4n²)) / (1 + z²/n) with p = k/n and
    z the two-sided normal quantile of `level`; its ends at 0 and n events are exactly 0 and 1."""
    check_number("level", level, 0.0, strict_low=True, high=1.0 - 1e-12)
    k, n = np.broadcast_arrays(np.asarray(successes), np.asarray(n))
    if not (np.issubdtype(k.dtype, np.integer) or np.issubdtype(k.dtype, np.bool_)) or not np.issubdtype(
        n.dtype, np.integer
    ):
        raise ValueError(f"successes and n must be integer counts, got {k.dtype} and {n.dtype}")
    if np.any(n <= 0) or np.any(k < 0) or np.any(k > n):
        raise ValueError("need 0 <= successes <= n and n > 0 for every interval")
    from scipy.stats import norm  # at first use: importing scipy.stats costs about 0.9 s

    z = norm.ppf(0.5 + level / 2.0)
    kf, nf = k.astype(float), n.astype(float)
    p = kf / nf
    denom = 1.0 + z**2 / nf
    centre = (p + z**2 / (2.0 * nf)) / denom
    half = z * np.sqrt(p * (1.0 - p) / nf + z**2 / (4.0 * nf**2)) / denom
    lo = np.where(k == 0, 0.0, np.clip(centre - half, 0.0, 1.0))  # exactly 0 and 1 there, not rounded
    hi = np.where(k == n, 1.0, np.clip(centre + half, 0.0, 1.0))
    return lo, hi


def _cell(value: float, lo: float, hi: float) -> dict:
    return {"value": float(value), "lo": float(lo), "hi": float(hi)}


def outcome_intervals(out: Outcomes, dt: float, level: float = LEVEL) -> dict:
    """One method's rates with Wilson intervals and its mean completion time (s) with a bootstrap
    interval over its completed trials (NaN where none completed)."""
    n = out.collision.size
    timeout = ~out.collision & ~out.completion
    counts = np.array([out.collision.sum(), out.completion.sum(), timeout.sum()])
    lo, hi = wilson_interval(counts, n, level)
    row = {name: _cell(counts[i] / n, lo[i], hi[i]) for i, name in enumerate(_RATES)}
    times = out.end_step[out.completion] * dt
    t_lo, t_hi = bootstrap_ci(times, level=level)
    row["completion_time_mean"] = _cell(times.mean() if times.size else math.nan, t_lo, t_hi)
    return row | {"trials": int(n), "completed": int(out.completion.sum())}


def table_intervals(outcomes: dict[str, Outcomes], dt: float, level: float = LEVEL) -> dict[str, dict]:
    """`outcome_intervals` of every method, in the given order."""
    return {name: outcome_intervals(out, dt, level) for name, out in outcomes.items()}


def paired_difference(a: Outcomes, b: Outcomes, dt: float, level: float = LEVEL) -> dict:
    """A minus B on the same trials: the collision and completion rate differences over all trials
    and the mean completion-time difference (s) over the trials both complete, each with a paired
    percentile bootstrap interval (NaN for the time where no trial is completed by both)."""
    if a.collision.shape != b.collision.shape:
        raise ValueError(f"paired outcomes need the same trials, got {a.collision.size} and {b.collision.size} trials")
    row = {}
    for name, x, y in (("collision_rate", a.collision, b.collision), ("completion_rate", a.completion, b.completion)):
        d = x.astype(float) - y.astype(float)
        row[name] = _cell(d.mean(), *bootstrap_ci(d, level=level))
    both = a.completion & b.completion
    d = (a.end_step[both] - b.end_step[both]) * dt
    row["completion_time_mean"] = _cell(d.mean() if d.size else math.nan, *bootstrap_ci(d, level=level))
    return row | {"trials": int(a.collision.size), "both_completed": int(both.sum())}


def parse_pairs(specs: list[str] | None, methods: list[str]) -> list[tuple[str, str]]:
    """`--paired A,B` options as (A, B) pairs of requested methods; a ValueError names a bad one."""
    pairs = []
    for spec in specs or []:
        parts = [s.strip() for s in spec.split(",")]
        if len(parts) != 2 or not all(parts) or parts[0] == parts[1]:
            raise ValueError(f"--paired {spec!r}: give two different methods as A,B (e.g. slide,robust-ra)")
        missing = [m for m in parts if m not in methods]
        if missing:
            raise ValueError(f"--paired {spec}: {', '.join(missing)} not in --methods ({','.join(methods)})")
        pairs.append((parts[0], parts[1]))
    return pairs


def intervals_record(outcomes: dict[str, Outcomes], dt: float, results: dict, level: float = LEVEL) -> dict:
    """The intervals of a results table (`comparisons.reports.tables.evaluate_methods`' JSON object: its human,
    trials and seed are copied) as one JSON object, with how they were computed."""
    return {
        "human": results["human"],
        "trials": results["trials"],
        "seed": results["seed"],
        "settings": interval_settings(level),
        "methods": table_intervals(outcomes, dt, level),
    }


def paired_lines(paired: dict[str, dict]) -> list[str]:
    """One printed line per `paired_difference` (keyed "A minus B"): differences in points and seconds."""
    lines = []
    for key, d in paired.items():
        pts = lambda c: f"{100 * c['value']:+.1f} points [{100 * c['lo']:+.1f}, {100 * c['hi']:+.1f}]"  # noqa: E731
        t = d["completion_time_mean"]
        lines.append(
            f"paired {key} on the same {d['trials']} trials: collision "
            f"{pts(d['collision_rate'])}, completion {pts(d['completion_rate'])}, completion time "
            f"{t['value']:+.3f} s [{t['lo']:+.3f}, {t['hi']:+.3f}] over the {d['both_completed']} both complete"
        )
    return lines


def interval_settings(level: float = LEVEL) -> dict:
    """How the intervals were computed, recorded beside them."""
    return {
        "level": level,
        "rates": f"{RATE_METHOD} score interval",
        "completion_time": {"method": "percentile bootstrap", "resamples": N_RESAMPLES, "seed": BOOT_SEED},
        "paired": "A minus B per trial; paired percentile bootstrap over the trials (times: trials both complete)",
    }
