"""Rollout shield: keep the nominal action while an imagined worst-case rollout that starts with it stays clear.

A learned reach-avoid value can be wrong where its policy is not robust; a short imagined rollout on
the model (the first action, then a follow-up policy, against a modelled adversary) is a direct
check (the ISAACS "imagine, then shield" idea). This filter is generic: the user supplies
`imagine(state, first_action, rows) -> worst failure margin over the imagined horizon` (> 0: the
rollout fails; `rows` say which item of the current batch each pair belongs to, for imaginers that
keep per-item context such as a belief). Where the nominal rollout is not clear by `margin`, the
filter takes, from a grid of candidate actions over the actuator box, the one closest to the
nominal (in box-normalised units) whose rollout is clear; where none is, the one with the most
clearance, and it says so (`fallback_used`, status "fallback"). Actions are always finite and in the box.

Fail closed: a rollout whose margin is NaN or infinite counts as failing, and so does every rollout
of a call to `imagine` that raises (the rows are then imagined one at a time, so one bad row does
not condemn the others). A nominal action outside the box is clipped first and reported (status
"clipped" where its rollout is then clear). Non-finite states or nominal actions raise a ValueError.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .interface import (
    STATUS_CLIPPED,
    STATUS_FALLBACK,
    STATUS_PASSTHROUGH,
    STATUS_SOLVED,
    FilterReport,
    check_batch,
    clip_to_box,
)

# (state (K, n), first action (K, m), rows (K,) into the filtered batch) -> (K,) worst failure margin
ImagineFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

MAX_CANDIDATES = 10_000


@dataclass(frozen=True)
class RolloutShieldConfig:
    margin: float = 0.0  # a rollout is clear when its worst failure margin is <= -margin
    grid: int = 9  # candidate actions per action dimension (a uniform grid over the box, corners included)

    def __post_init__(self):
        m = self.margin
        if (
            isinstance(m, (bool, np.bool_))
            or not isinstance(m, (int, float, np.integer, np.floating))
            or not (np.isfinite(m) and m >= 0)
        ):
            raise ValueError(f"margin must be a finite distance >= 0, got {m!r}")
        if isinstance(self.grid, (bool, np.bool_)) or not isinstance(self.grid, (int, np.integer)):
            raise ValueError(f"grid must be a whole number of candidates per dimension, got {self.grid!r}")
        if self.grid < 2:
            raise ValueError(f"grid needs at least 2 candidates per dimension (the box's ends), got {self.grid}")


def candidate_grid(low: np.ndarray, high: np.ndarray, per_dim: int) -> np.ndarray:
    """(per_dim ** m, m) actions on a uniform grid over the box [low, high], corners included."""
    m = low.size
    if per_dim**m > MAX_CANDIDATES:
        raise ValueError(
            f"a grid of {per_dim} per dimension over {m} action dimensions has {per_dim**m} "
            f"candidates (more than {MAX_CANDIDATES}); lower RolloutShieldConfig.grid"
        )
    axes = [np.linspace(lo, hi, per_dim) for lo, hi in zip(low, high)]
    return np.array(list(itertools.product(*axes)), dtype=float)


class RolloutShield:
    """Imagined-rollout safety filter (SafetyFilter protocol); see the module docstring."""

    def __init__(
        self, imagine: ImagineFn, low: np.ndarray, high: np.ndarray, config: RolloutShieldConfig = RolloutShieldConfig()
    ):
        self.imagine, self.config = imagine, config
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        if (
            self.low.shape != self.high.shape
            or self.low.ndim != 1
            or np.any(self.low >= self.high)
            or not np.all(np.isfinite(self.low))
            or not np.all(np.isfinite(self.high))
        ):
            raise ValueError(f"the box needs finite low < high of one 1-D shape, got {self.low} and {self.high}")
        self.candidates = candidate_grid(self.low, self.high, config.grid)
        self._scale = 0.5 * (self.high - self.low)

    def _call(self, state: np.ndarray, action: np.ndarray, rows: np.ndarray) -> np.ndarray:
        m = np.asarray(self.imagine(state, action, rows), dtype=float).reshape(-1)
        if m.shape[0] != action.shape[0]:
            raise ValueError(f"imagine returned {m.shape[0]} margins for {action.shape[0]} rollouts")
        return m

    def _margins(self, state: np.ndarray, action: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Worst failure margins (K,); non-finite ones, and those of rollouts whose imagine raised, are +inf."""
        try:
            m = self._call(state, action, rows)
        except ValueError as err:
            if "margins for" in str(err):  # a wrong-sized answer is the imaginer's bug: say so
                raise
            m = self._one_at_a_time(state, action, rows)
        except Exception:  # noqa: BLE001 (fail closed on whatever the user's model raises)
            m = self._one_at_a_time(state, action, rows)
        return np.where(np.isfinite(m), m, np.inf)

    def _one_at_a_time(self, state: np.ndarray, action: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """After a batched imagine raised: each rollout alone, and +inf for those that raise again."""
        out = np.full(action.shape[0], np.inf)
        for k in range(action.shape[0]):  # the exception path only
            try:
                out[k] = self._call(state[k : k + 1], action[k : k + 1], rows[k : k + 1])[0]
            except Exception:  # noqa: BLE001
                pass
        return out

    def filter(self, state: np.ndarray, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        state = check_batch("state", state)
        raw = check_batch("nominal action", nominal, self.low.size)
        if raw.shape[0] != state.shape[0]:
            raise ValueError(f"state has {state.shape[0]} rows but the nominal action {raw.shape[0]}")
        if state.shape[0] == 0:  # nothing to imagine
            return raw.copy(), FilterReport.passthrough(0)
        nominal = clip_to_box(raw, self.low, self.high)
        clipped = np.any(nominal != raw, axis=1)
        b = state.shape[0]
        worst = self._margins(state, nominal, np.arange(b))
        flagged = ~(worst <= -self.config.margin)
        action, chosen = nominal.copy(), worst.copy()
        fallback = np.zeros(b, bool)
        rows = np.flatnonzero(flagged)
        if rows.size:
            k = self.candidates.shape[0]
            rep = np.repeat(rows, k)
            cand = np.tile(self.candidates, (rows.size, 1))
            margins = self._margins(state[rep], cand, rep).reshape(rows.size, k)
            clear = margins <= -self.config.margin
            dist = (((self.candidates[None] - nominal[rows, None]) / self._scale) ** 2).sum(-1)
            best = np.where(clear.any(1), np.where(clear, dist, np.inf).argmin(1), margins.argmin(1))
            action[rows] = self.candidates[best]
            chosen[rows] = margins[np.arange(rows.size), best]
            fallback[rows] = ~clear.any(1)
        status = np.full(b, STATUS_PASSTHROUGH, dtype=object)
        status[clipped] = STATUS_CLIPPED
        status[flagged] = STATUS_SOLVED
        status[fallback] = STATUS_FALLBACK
        report = FilterReport(
            intervened=flagged | clipped,
            safety_value=worst,
            solver_status=status,
            fallback_used=fallback,
            extras={"chosen_margin": chosen},
        )
        return clip_to_box(action, self.low, self.high), report
