"""A hybrid switch: a prediction-informed controller while its inference hypothesis holds, a
robust one when the evidence says it does not, and back, with hysteresis.

A prediction-informed safety policy (e.g. one trained against an adversary confined to a
predicted set of human actions) is only as safe as the hypothesis "the person acts inside the
predicted set". `HypothesisMonitor` watches a per-item scalar *excess* each control step — how far
the measured behaviour left the prediction (e.g. N·m of the person's torque outside the predicted
torque bound, or a negative log-likelihood above a threshold) — and decides per item:

- enter the robust mode after `enter_after` violations (excess > `tolerance`) among the last
  `window` observed steps;
- return to the prediction-informed mode after `exit_after` consecutive clean observed steps;
- a step with no observation (e.g. the first step, where there is no previous state) changes
  nothing; a non-finite excess counts as a violation (the hypothesis cannot be checked);
- a fresh episode starts in the prediction-informed mode, or (`start_robust`) in the robust one,
  leaving it after `exit_after` clean observed steps.

`HybridSwitch` is a controller (state batch (B, n) -> action batch (B, m)) built on it: it calls
both controllers every step (learned controllers that track their own state must see every step),
takes the acting one's action, and never returns a non-finite or out-of-box action: a non-finite
row of the acting controller is replaced by the other controller's row, and if both are non-finite
by the box centre; its `last_report` says per item which controller acted and why. Nothing here
knows about arms or predictors (safefilters stays generic)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .interface import STATUS_FAILED, STATUS_FALLBACK, STATUS_PASSTHROUGH, FilterReport

PRIMARY, ROBUST = "primary", "robust"
# reasons, per item and step (FilterReport.extras["reason"])
WHY_HOLDS = "hypothesis holds"
WHY_NO_EVIDENCE = "no observation this step"
WHY_ENTERED = "entered robust: violations in window reached enter_after"
WHY_WAITING = "robust: waiting for exit_after clean steps"
WHY_RETURNED = "returned: exit_after clean steps"
WHY_NONFINITE_SIGNAL = "monitor signal not finite (counted as a violation)"
WHY_NONFINITE_ACTION = "acting controller's action not finite: the other controller's action used"
WHY_BOTH_NONFINITE = "both actions not finite: box centre used"


@dataclass(frozen=True)
class SwitchConfig:
    """Hysteresis of the switch (counts are in control steps)."""

    tolerance: float = 0.0  # a step violates the hypothesis when its excess is above this (signal units)
    window: int = 3  # length of the sliding window in which violations are counted
    enter_after: int = 1  # violations within the window that hand control to the robust controller
    exit_after: int = 10  # consecutive clean steps in robust mode that hand control back
    # the mode of a fresh episode: False trusts the hypothesis until evidence speaks against it; True
    # starts robust and hands over only after exit_after clean observed steps (evidence for it)
    start_robust: bool = False

    def __post_init__(self):
        t = self.tolerance
        if not isinstance(t, (int, float, np.integer, np.floating)) or isinstance(t, bool) or not (0.0 <= t < np.inf):
            raise ValueError(f"SwitchConfig.tolerance must be a finite number >= 0, got {t!r}")
        for name in ("window", "enter_after", "exit_after"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ValueError(f"SwitchConfig.{name} must be an integer >= 1, got {v!r}")
        if not isinstance(self.start_robust, (bool, np.bool_)):
            raise ValueError(f"SwitchConfig.start_robust must be True or False, got {self.start_robust!r}")
        if self.enter_after > self.window:
            raise ValueError(f"SwitchConfig.enter_after ({self.enter_after}) must be <= window ({self.window})")


class HypothesisMonitor:
    """Per-item hysteresis state: a ring of the last `window` observed steps' violation flags,
    the mode, and the clean-step count in robust mode."""

    def __init__(self, config: SwitchConfig = SwitchConfig()):
        self.config = config
        self.reset(0)

    def reset(self, batch: int) -> None:
        self._ring = np.zeros((batch, self.config.window), dtype=bool)
        self._pos = np.zeros(batch, dtype=int)  # next ring slot per item (items observe at different steps)
        self.robust = np.full(batch, bool(self.config.start_robust))
        self.clean = np.zeros(batch, dtype=int)

    @property
    def violations(self) -> np.ndarray:
        """(B,) violations among the last `window` observed steps."""
        return self._ring.sum(axis=1)

    def update(self, excess, observed=None) -> tuple[np.ndarray, np.ndarray]:
        """Feed one step's excess (B,) (and which items were observed, default all); return
        (robust (B,) bool: the mode for this step's action, reason (B,) str)."""
        e = np.asarray(excess, dtype=float).reshape(-1)
        b = e.size
        if self._ring.shape[0] != b:
            if self._ring.shape[0] not in (0, b):
                raise ValueError(f"batch changed from {self._ring.shape[0]} to {b} items; call reset(batch) first")
            self.reset(b)
        obs = np.ones(b, dtype=bool) if observed is None else np.asarray(observed, dtype=bool).reshape(-1)
        if obs.size != b:
            raise ValueError(f"observed must have {b} entries, got {obs.size}")
        c = self.config
        finite = np.isfinite(e)
        with np.errstate(invalid="ignore"):
            violated = obs & (~finite | (e > c.tolerance))
        rows = np.flatnonzero(obs)
        self._ring[rows, self._pos[rows]] = violated[rows]
        self._pos[rows] = (self._pos[rows] + 1) % c.window
        was = self.robust.copy()
        enter = ~was & obs & (self.violations >= c.enter_after)
        self.clean = np.where(was & obs, np.where(violated, 0, self.clean + 1), self.clean)
        leave = was & (self.clean >= c.exit_after)
        self.robust = (was | enter) & ~leave
        self.clean = np.where(leave | enter, 0, self.clean)
        if leave.any():
            self._ring[leave] = False  # a fresh window after returning
        reason = np.full(b, WHY_HOLDS, dtype=object)
        reason[~obs & ~was] = WHY_NO_EVIDENCE
        reason[was & ~leave] = WHY_WAITING
        reason[enter] = WHY_ENTERED
        reason[leave] = WHY_RETURNED
        reason[obs & ~finite] = WHY_NONFINITE_SIGNAL
        return self.robust.copy(), reason


class HybridSwitch:
    """A controller: `primary` while the monitor's hypothesis holds, `robust` otherwise.

    `signal(state)` returns (excess (B,), observed (B,) bool) for this step; it is called before
    either controller. `low`, `high`: the actuator box every returned action lies in."""

    def __init__(
        self,
        primary: Callable[[np.ndarray], np.ndarray],
        robust: Callable[[np.ndarray], np.ndarray],
        signal: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
        low,
        high,
        config: SwitchConfig = SwitchConfig(),
    ):
        self.primary, self.robust, self.signal = primary, robust, signal
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        if self.low.shape != self.high.shape or self.low.ndim != 1 or np.any(~(self.low <= self.high)):
            raise ValueError(f"HybridSwitch box needs finite low <= high vectors of one shape, got {low} and {high}")
        self.monitor = HypothesisMonitor(config)
        self.last_report: FilterReport | None = None

    def reset(self, batch: int) -> None:
        self.monitor.reset(batch)
        for part in (self.primary, self.robust, self.signal):
            if hasattr(part, "reset"):
                part.reset(batch)

    def _action(self, controller, state, b: int) -> np.ndarray:
        a = np.asarray(controller(state), dtype=float)
        if a.shape != (b, self.low.size):
            raise ValueError(f"a controller returned shape {a.shape}, expected ({b}, {self.low.size})")
        return a

    def __call__(self, state) -> np.ndarray:
        state = np.asarray(state, dtype=float)
        b = state.shape[0]
        excess, observed = self.signal(state)
        robust, reason = self.monitor.update(excess, observed)
        a_p, a_r = self._action(self.primary, state, b), self._action(self.robust, state, b)
        ok_p, ok_r = np.isfinite(a_p).all(1), np.isfinite(a_r).all(1)
        acting = np.where(robust, ok_r | ~ok_p, ok_p | ~ok_r)  # True: the intended controller is usable
        use_robust = np.where(acting, robust, ~robust)
        action = np.where(use_robust[:, None], a_r, a_p)
        both_bad = ~ok_p & ~ok_r
        reason = reason.copy()
        reason[~acting] = WHY_NONFINITE_ACTION
        reason[both_bad] = WHY_BOTH_NONFINITE
        action = np.where(np.isfinite(action), action, 0.5 * (self.low + self.high))
        action = np.clip(action, self.low, self.high)
        status = np.where(use_robust, STATUS_FALLBACK, STATUS_PASSTHROUGH).astype(object)
        status[both_bad] = STATUS_FAILED
        ex = np.asarray(excess, dtype=float).reshape(-1)
        self.last_report = FilterReport(
            intervened=use_robust | both_bad,
            safety_value=ex,
            solver_status=status,
            fallback_used=use_robust | both_bad,
            extras={
                "acting": np.where(use_robust, ROBUST, PRIMARY).astype(object),
                "reason": reason,
                "violations_in_window": self.monitor.violations,
                "clean_steps": self.monitor.clean.copy(),
                "observed": np.asarray(observed, dtype=bool).reshape(-1),
            },
        )
        return action


__all__ = ["SwitchConfig", "HypothesisMonitor", "HybridSwitch", "PRIMARY", "ROBUST"]
