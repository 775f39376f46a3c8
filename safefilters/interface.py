"""Controller and safety-filter protocols, the filter report, wrapping and chaining.

Everything is batch-first numpy: a state batch (B, n) maps to an action batch (B, m). A filter takes
the state and a nominal action and returns a safe action plus a `FilterReport` saying, per item,
what it did. Filters compose in user code: `Filtered(my_controller, chain(ssa, value_filter))`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

# solver status codes shared by all filters (one small vocabulary, documented here)
STATUS_PASSTHROUGH = "passthrough"  # no constraint active; nominal action kept
STATUS_SOLVED = "solved"  # optimisation solved to tolerance
STATUS_CLIPPED = "clipped"  # the nominal action was outside the actuator box and was clipped into it
STATUS_RELAXED = "relaxed"  # infeasible; slack-relaxed problem solved, constraint violated
STATUS_FALLBACK = "fallback"  # filter switched to its fallback policy
STATUS_FAILED = "failed"  # solver failed; a documented emergency action was used


@runtime_checkable
class Controller(Protocol):
    """Maps a state batch (B, n) to an action batch (B, m)."""

    def __call__(self, state: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class SafetyFilter(Protocol):
    """Maps (state (B, n), nominal action (B, m)) to (safe action (B, m), report)."""

    def filter(self, state: np.ndarray, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]: ...


@dataclass
class FilterReport:
    """What a filter did, per batch item (cbfkit-style explicit report)."""

    intervened: np.ndarray  # (B,) bool: the action differs from the nominal one
    safety_value: np.ndarray  # (B,) float: the filter's safety measure (its own sign convention)
    solver_status: np.ndarray  # (B,) str: one of the STATUS_* codes
    fallback_used: np.ndarray  # (B,) bool: a fallback (relaxation, backup policy) produced the action
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    stages: list[FilterReport] = field(default_factory=list)  # per-filter reports of a chain

    @classmethod
    def passthrough(cls, batch: int, safety_value: np.ndarray | None = None) -> FilterReport:
        value = np.full(batch, np.nan) if safety_value is None else np.asarray(safety_value, dtype=float)
        return cls(
            np.zeros(batch, bool), value, np.full(batch, STATUS_PASSTHROUGH, dtype=object), np.zeros(batch, bool)
        )


def check_batch(name: str, array: np.ndarray, width: int | None = None) -> np.ndarray:
    """Validate a (B, width) finite float batch and return it as float64; raise a clear error if not."""
    a = np.asarray(array, dtype=float)
    if a.ndim != 2 or (width is not None and a.shape[1] != width):
        want = f"(B, {width})" if width is not None else "(B, n)"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
        raise ValueError(f"{name} contains NaN or inf in rows {bad[:5].tolist()}{'...' if bad.size > 5 else ''}")
    return a


def check_number(name: str, value, low: float = -np.inf, strict_low: bool = False, high: float = np.inf) -> None:
    """Raise a ValueError naming the config field `name` unless value is a finite real number in range
    (low < value if strict_low else low <= value; value <= high). Configs call it at construction."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    ok = ok and bool(np.isfinite(value)) and (value > low if strict_low else value >= low) and value <= high
    if not ok:
        rng = [
            f"> {low}" if strict_low else (f">= {low}" if np.isfinite(low) else ""),
            f"<= {high}" if np.isfinite(high) else "",
        ]
        want = " and ".join(r for r in rng if r)
        raise ValueError(f"{name} must be a finite number{' ' + want if want else ''}, got {value!r}")


def clip_to_box(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Clip into the actuator box; non-finite entries become the box centre (never leave the box)."""
    a = np.where(np.isfinite(action), action, 0.5 * (low + high))
    return np.clip(a, low, high)


class Filtered:
    """A controller wrapped in a safety filter; the last report is kept in `last_report`."""

    def __init__(self, nominal: Controller, safety_filter: SafetyFilter):
        self.nominal, self.safety_filter = nominal, safety_filter
        self.last_report: FilterReport | None = None

    def __call__(self, state: np.ndarray) -> np.ndarray:
        action, self.last_report = self.safety_filter.filter(state, self.nominal(state))
        return action

    def reset(self, batch: int) -> None:
        for part in (self.nominal, self.safety_filter):
            if hasattr(part, "reset"):
                part.reset(batch)


class ChainedFilter:
    """Filters applied in order: each one's output is the next one's nominal action."""

    def __init__(self, filters: Sequence[SafetyFilter]):
        if not filters:
            raise ValueError("chain() needs at least one filter")
        self.filters = list(filters)

    def filter(self, state: np.ndarray, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        reports, action = [], nominal
        for f in self.filters:
            action, report = f.filter(state, action)
            reports.append(report)
        last = reports[-1]
        merged = FilterReport(
            intervened=np.any([r.intervened for r in reports], axis=0),
            safety_value=last.safety_value,
            solver_status=last.solver_status,
            fallback_used=np.any([r.fallback_used for r in reports], axis=0),
            stages=reports,
        )
        return action, merged

    def reset(self, batch: int) -> None:
        for f in self.filters:
            if hasattr(f, "reset"):
                f.reset(batch)


def chain(*filters: SafetyFilter) -> ChainedFilter:
    """Compose filters left to right."""
    return ChainedFilter(filters)


class ActuatorBoxFilter:
    """The simplest filter: clip into the actuator box (and replace non-finite entries).

    Its safety value is the largest box violation of the nominal action (0 when inside).
    """

    def __init__(self, low: np.ndarray, high: np.ndarray):
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        if self.low.shape != self.high.shape or np.any(self.low > self.high):
            raise ValueError(f"box needs low <= high of one shape, got {self.low} and {self.high}")

    def filter(self, state: np.ndarray, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        nominal = np.asarray(nominal, dtype=float)
        if nominal.ndim != 2 or nominal.shape[1] != self.low.size:
            raise ValueError(f"nominal action must have shape (B, {self.low.size}), got {nominal.shape}")
        action = clip_to_box(nominal, self.low, self.high)
        with np.errstate(invalid="ignore"):
            violation = np.nan_to_num(np.maximum(nominal - self.high, self.low - nominal), nan=np.inf).max(axis=1)
        changed = ~np.all(action == nominal, axis=1)
        status = np.where(changed, STATUS_CLIPPED, STATUS_PASSTHROUGH).astype(object)
        return action, FilterReport(changed, np.maximum(violation, 0.0), status, np.zeros(len(action), bool))
