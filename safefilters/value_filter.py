"""Value-threshold safety filter: keep the nominal action while its worst-case value stays safe.

Given a reach-avoid value `Q(x, u)` that already takes the adversary's worst response (V <= 0 is
safe, the ISAACS/paper convention) and a fallback policy (the learned reach-avoid robot policy),
the filter keeps `u_nom` where `Q(x, u_nom) <= threshold` and uses the fallback action elsewhere.
A negative threshold leaves a margin for value-approximation error. A nominal action outside the
box is clipped first (reported: intervened, status "clipped"); a non-finite value counts as unsafe.
The report carries the value of the (clipped) nominal action and whether the fallback was used;
actions are always finite and in the box.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .interface import (
    STATUS_CLIPPED,
    STATUS_FALLBACK,
    STATUS_PASSTHROUGH,
    FilterReport,
    check_batch,
    check_number,
    clip_to_box,
)

ValueFn = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (state (B, n), action (B, m)) -> (B,)
PolicyFn = Callable[[np.ndarray], np.ndarray]  # state (B, n) -> action (B, m)


@dataclass(frozen=True)
class ValueFilterConfig:
    """When the value filter switches to its fallback."""

    threshold: float = 0.0  # switch to the fallback when Q(x, u_nom) > threshold

    def __post_init__(self):
        check_number("threshold", self.threshold)


class ValueThresholdFilter:
    """Least-restrictive switching filter on a learned worst-case value (SafetyFilter protocol)."""

    def __init__(
        self,
        value: ValueFn,
        fallback: PolicyFn,
        low: np.ndarray,
        high: np.ndarray,
        config: ValueFilterConfig = ValueFilterConfig(),
    ):
        self.value, self.fallback, self.config = value, fallback, config
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        if (
            self.low.ndim != 1
            or self.low.shape != self.high.shape
            or not np.all(np.isfinite(self.low))
            or not np.all(np.isfinite(self.high))
            or np.any(self.low > self.high)
        ):
            raise ValueError(f"the box needs finite low <= high of one 1-D shape, got {self.low} and {self.high}")

    def filter(self, state: np.ndarray, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        state = check_batch("state", state)
        raw = check_batch("nominal action", nominal, self.low.size)
        if raw.shape[0] != state.shape[0]:
            raise ValueError(f"state has {state.shape[0]} rows but the nominal action {raw.shape[0]}")
        if state.shape[0] == 0:  # nothing to ask the value function about
            return raw.copy(), FilterReport.passthrough(0)
        nominal = clip_to_box(raw, self.low, self.high)
        clipped = np.any(nominal != raw, axis=1)
        q = np.asarray(self.value(state, nominal), dtype=float).reshape(-1)
        if q.shape[0] != state.shape[0]:
            raise ValueError(f"value function returned {q.shape[0]} values for a batch of {state.shape[0]}")
        unsafe = ~(np.isfinite(q) & (q <= self.config.threshold))  # NaN or infinite values count as unsafe
        action = nominal.copy()
        if unsafe.any():  # the fallback sees the whole batch, so stateful policies stay consistent
            backup = np.asarray(self.fallback(state), dtype=float)
            if backup.shape != nominal.shape:
                raise ValueError(f"fallback returned shape {backup.shape}, expected {nominal.shape}")
            action[unsafe] = clip_to_box(backup[unsafe], self.low, self.high)
        status = np.where(unsafe, STATUS_FALLBACK, np.where(clipped, STATUS_CLIPPED, STATUS_PASSTHROUGH)).astype(object)
        report = FilterReport(
            intervened=unsafe | clipped, safety_value=q, solver_status=status, fallback_used=unsafe.copy()
        )
        return action, report
