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
STATUS_FALLBACK = "fallback"  # filter switched to its fallback policy (or a documented emergency action)
STATUS_FAILED = "failed"  # solver failed; a documented emergency action was used

# The codes from least to most severe: a chain reports, per item, its most severe stage. A clip only
# moves the action to the box edge; a solved optimisation changes it by a constraint; a relaxed one
# could not meet its constraint; a fallback abandons the filter's own action; a failure abandons the solver.
STATUS_SEVERITY = (STATUS_PASSTHROUGH, STATUS_CLIPPED, STATUS_SOLVED, STATUS_RELAXED, STATUS_FALLBACK, STATUS_FAILED)


def status_severity(status: np.ndarray) -> np.ndarray:
    """(B,) int rank of each STATUS_* code in STATUS_SEVERITY (0 = passthrough); an unknown code raises."""
    status = np.asarray(status, dtype=object).reshape(-1)
    hit = status[:, None] == np.array(STATUS_SEVERITY, dtype=object)[None, :]
    known = hit.any(axis=1)
    if not known.all():
        unknown = sorted({str(s) for s in status[~known]})
        raise ValueError(f"unknown solver status {unknown}; the codes are {', '.join(STATUS_SEVERITY)}")
    return hit.argmax(axis=1)


@runtime_checkable
class Controller(Protocol):
    """Maps a state batch (B, n) to an action batch (B, m).

    Optional: a stateful controller also has `reset(batch)` (see `Resettable`), called before a new
    batch of episodes; one that filters its action keeps its last report in `last_report` (see
    `ReportingController`)."""

    def __call__(self, state: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class SafetyFilter(Protocol):
    """Maps (state (B, n), nominal action (B, m)) to (safe action (B, m), report).

    Optional: a stateful filter (one holding a history, a warm start or a monitor) also has
    `reset(batch)` (see `Resettable`); wrappers and chains forward it to every part that has one."""

    def filter(self, state: np.ndarray, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]: ...


@runtime_checkable
class Resettable(Protocol):
    """A controller or filter with per-episode state: `reset(batch)` forgets it before `batch` new episodes."""

    def reset(self, batch: int) -> None: ...


@runtime_checkable
class ReportingController(Controller, Protocol):
    """A controller that says what its filter did at its last call (None before the first)."""

    last_report: FilterReport | None


def reset_parts(batch: int, *parts: object) -> None:
    """Reset every part that is `Resettable`, in order (parts without state are skipped)."""
    for part in parts:
        if isinstance(part, Resettable):
            part.reset(batch)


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
    """A controller wrapped in a safety filter (a `ReportingController`); the last report is kept in
    `last_report`, and `reset(batch)` resets the nominal controller and the filter where they have state."""

    def __init__(self, nominal: Controller, safety_filter: SafetyFilter):
        self.nominal, self.safety_filter = nominal, safety_filter
        self.last_report: FilterReport | None = None

    def __call__(self, state: np.ndarray) -> np.ndarray:
        action, self.last_report = self.safety_filter.filter(state, self.nominal(state))
        return action

    def reset(self, batch: int) -> None:
        reset_parts(batch, self.nominal, self.safety_filter)


def merge_reports(reports: Sequence[FilterReport]) -> FilterReport:
    """One report for filters applied in sequence, per item: the status of the most severe stage
    (STATUS_SEVERITY; ties go to the first such stage) with that stage's safety value (stages use
    different sign conventions, so values are never compared across stages, only carried), and
    `intervened` and `fallback_used` if any stage says so. `extras["stage"]` is the index of the
    stage whose status and value are reported; `stages` holds every stage's own report."""
    if not reports:
        raise ValueError("merge_reports needs at least one report")
    severity = np.stack([status_severity(r.solver_status) for r in reports])  # (S, B)
    worst = severity.argmax(axis=0)  # argmax: the first stage among equally severe ones
    items = np.arange(severity.shape[1])
    status = np.stack([np.asarray(r.solver_status, dtype=object) for r in reports])
    value = np.stack([np.asarray(r.safety_value, dtype=float).reshape(-1) for r in reports])
    return FilterReport(
        intervened=np.any([r.intervened for r in reports], axis=0),
        safety_value=value[worst, items],
        solver_status=status[worst, items],
        fallback_used=np.any([r.fallback_used for r in reports], axis=0),
        extras={"stage": worst},
        stages=list(reports),
    )


class ChainedFilter:
    """Filters applied in order: each one's output is the next one's nominal action. The report is
    `merge_reports` of the stages'; `reset(batch)` resets every stage that has state."""

    def __init__(self, filters: Sequence[SafetyFilter]):
        if not filters:
            raise ValueError("chain() needs at least one filter")
        self.filters = list(filters)

    def filter(self, state: np.ndarray, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        reports, action = [], nominal
        for f in self.filters:
            action, report = f.filter(state, action)
            reports.append(report)
        return action, merge_reports(reports)

    def reset(self, batch: int) -> None:
        reset_parts(batch, *self.filters)


def chain(*filters: SafetyFilter) -> ChainedFilter:
    """Compose filters left to right."""
    return ChainedFilter(filters)


class ActuatorBoxFilter:
    """The simplest filter: clip into a finite actuator box.

    Its safety value is the largest box violation of the nominal action (0 when inside, +inf for a
    non-finite one). A nominal row with a NaN or infinite entry has no meaningful clip: it gets the
    box centre there (clipped elsewhere), reported as a fallback (intervened, status "fallback").
    """

    def __init__(self, low: np.ndarray, high: np.ndarray):
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        if self.low.ndim != 1 or self.low.shape != self.high.shape:
            raise ValueError(f"box needs low and high vectors of one shape, got {self.low} and {self.high}")
        if not (np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high))):
            raise ValueError(
                f"box bounds must be finite (an infinite bound clips nothing and leaves no box centre "
                f"for a non-finite action), got low {self.low} and high {self.high}"
            )
        if np.any(self.low > self.high):
            raise ValueError(f"box needs low <= high, got {self.low} and {self.high}")

    def filter(self, state: np.ndarray, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        nominal = np.asarray(nominal, dtype=float)
        if nominal.ndim != 2 or nominal.shape[1] != self.low.size:
            raise ValueError(f"nominal action must have shape (B, {self.low.size}), got {nominal.shape}")
        rows = np.shape(state)[0] if np.ndim(state) >= 1 else None
        if rows != nominal.shape[0]:
            raise ValueError(f"state has {rows} rows but the nominal action {nominal.shape[0]}")
        action = clip_to_box(nominal, self.low, self.high)
        nonfinite = ~np.isfinite(nominal).all(axis=1)
        with np.errstate(invalid="ignore"):
            violation = np.maximum(nominal - self.high, self.low - nominal).max(axis=1, initial=0.0)
        violation = np.where(nonfinite, np.inf, violation)
        changed = ~np.all(action == nominal, axis=1)
        status = np.where(changed, STATUS_CLIPPED, STATUS_PASSTHROUGH).astype(object)
        status[nonfinite] = STATUS_FALLBACK
        return action, FilterReport(changed, violation, status, nonfinite)
