"""Deploying trained reach-avoid policies on the scene: directly, as a value-threshold filter, or
shielded by imagined rollouts of their own game.

A learned policy acts on the game state x_e, which for the belief games holds the 1 s end-effector
history the predictor reads. That state lives in one explicit object, a `GameTracker`, advanced
once per control step by whoever runs the loop (`Tracking` does it for a controller); the
controllers and filters built on a tracker only read it. So two learned filters of one game in a
chain share one history, one predictor call and one nominal plan per step, and filtering the same
state twice changes nothing.

    tracker = GameTracker(game)
    controller = Tracking(Filtered(nominal, LearnedValueFilter(solver, tracker)), tracker)
    action = controller(x)          # tracker.update(x), then the filter reads the tracked state
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from safefilters.interface import STATUS_FAILED, FilterReport, reset_parts
from safefilters.rollout_shield import RolloutShield, RolloutShieldConfig
from safefilters.value_filter import ValueFilterConfig, ValueThresholdFilter

from .games import ArmGame
from .reach_avoid.solver import ReachAvoidSolver
from .scene import OBS_DIM, check_state

# Observations are float32: a finite joint state far outside anything trained (e.g. 1e200 rad/s)
# would overflow to inf. The networks' outputs are squashed into the torque box, so clamping the
# observation keeps the action finite and in the box; no trained state comes near this bound.
# A NaN (e.g. a predictor whose belief went NaN) is not a large number and stays NaN: the policy
# refuses to act on it, and the filters report those rows as failed (see `GameTracker.nonfinite`).
OBS_CLAMP = 1e6


def clamp_observation(obs: torch.Tensor) -> torch.Tensor:
    """±inf (and anything beyond ±OBS_CLAMP) to ±OBS_CLAMP; NaN stays NaN (torch.clamp keeps it)."""
    return obs.clamp(-OBS_CLAMP, OBS_CLAMP)


def _report_nonfinite(report: FilterReport, bad: np.ndarray) -> FilterReport:
    """Mark the rows whose observation held NaN: status failed, fallback used, intervened (their
    action is the filter's emergency one), and `extras["nonfinite_observation"]`."""
    report.extras["nonfinite_observation"] = bad.copy()
    if bad.any():
        report.solver_status = np.where(bad, STATUS_FAILED, report.solver_status).astype(object)
        report.fallback_used = report.fallback_used | bad
        report.intervened = report.intervened | bad
    return report


class GameTracker:
    """The deployed game state of a batch, advanced once per control step by `update(x)`.

    It caches what every reader of the step needs (the observation and the adversary's admissible
    box), so the predictor and the nominal plan run once per step however many filters read them."""

    def __init__(self, game):
        self.game = game
        if hasattr(game, "reuse_plans"):  # a belief game: an ended trial's frozen state keeps its plan
            game.reuse_plans = True
        self.reset()

    def reset(self, batch: int | None = None) -> None:
        """Forget the history (a new batch of episodes starts with the next `update`)."""
        self._state: torch.Tensor | None = None
        self._x: torch.Tensor | None = None
        self._obs: torch.Tensor | None = None
        self._box: tuple[torch.Tensor, torch.Tensor] | None = None
        self.steps = 0

    def update(self, state) -> None:
        """Advance the game state with the measured joint state batch (B, 8)."""
        x = check_state(state)
        if self._state is not None and self._state.shape[0] != x.shape[0]:
            raise ValueError(f"batch changed from {self._state.shape[0]} to {x.shape[0]} rows; call reset() first")
        # an empty batch has nothing to track (the belief games' history cannot be shaped from no rows)
        self._state = x if x.shape[0] == 0 else self.game.track(self._state, x)
        self._x, self._obs, self._box = x, None, None
        self.steps += 1

    @property
    def state(self) -> torch.Tensor | None:
        """The game state of the last update (None before the first)."""
        return self._state

    def require(self, state) -> torch.Tensor:
        """The tracked game state, after checking that `state` is the joint state it was last
        updated with (a reader called on another state would act on a stale history)."""
        x = check_state(state)
        if self._x is None:
            raise ValueError(
                "the game tracker has not seen this batch: call tracker.update(x) once per control "
                "step before the learned filters read it (or wrap the controller in Tracking)"
            )
        if x.shape != self._x.shape or not torch.equal(x, self._x):
            raise ValueError(
                "state differs from the one the game tracker was last updated with: call "
                "tracker.update(x) once per control step, before the filters that read it"
            )
        assert self._state is not None  # update() sets it together with _x
        return self._state

    def observation(self) -> torch.Tensor:
        """x_e's observation (B, obs_dim), float32, clamped to ±OBS_CLAMP; NaN where the game's
        observation is NaN (rows in `nonfinite()`), never replaced by a number."""
        if self._obs is None and self._require_updated().shape[0] == 0:
            self._obs = torch.zeros(0, int(self.game.obs_dim))
        if self._obs is None:
            self._obs = clamp_observation(self.game.observe(self._require_updated()))
        return self._obs

    def nonfinite(self) -> np.ndarray:
        """(B,) bool: the rows whose observation holds a NaN (e.g. a NaN belief from the predictor)."""
        return torch.isnan(self.observation()).any(dim=1).numpy()

    def require_finite(self, who: str) -> torch.Tensor:
        """The observation, or a ValueError naming the rows that hold NaN (`who` refuses to act on them)."""
        bad = np.flatnonzero(self.nonfinite())
        if bad.size:
            raise ValueError(
                f"{who}: the observation of rows {bad[:5].tolist()}{'...' if bad.size > 5 else ''} holds NaN "
                "(the belief game's predictor or plan returned NaN); refusing to act on it"
            )
        return self.observation()

    def adversary_box(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The adversary's admissible box at x_e (the inferred bound for the belief games)."""
        if self._box is None and self._require_updated().shape[0] == 0:
            lo, hi = self.game.adversary_full_box()
            self._box = lo.expand(0, -1), hi.expand(0, -1)
        if self._box is None:
            self._box = self.game.adversary_box(self._require_updated())
        return self._box

    def _require_updated(self) -> torch.Tensor:
        if self._state is None:
            raise ValueError("the game tracker has no state yet: call tracker.update(x) first")
        return self._state


class Tracking:
    """A controller whose learned parts read `trackers`: each call advances every tracker once with the
    measured state, then runs the controller. `reset(batch)` resets both; `last_report` is the controller's."""

    def __init__(self, controller: Callable[[np.ndarray], np.ndarray], *trackers: GameTracker):
        if not trackers:
            raise ValueError("Tracking needs at least one GameTracker")
        self.controller, self.trackers = controller, trackers

    def __call__(self, state) -> np.ndarray:
        for t in self.trackers:
            t.update(state)
        return self.controller(state)

    def reset(self, batch: int) -> None:
        for t in self.trackers:
            t.reset(batch)
        reset_parts(batch, self.controller)

    @property
    def last_report(self) -> FilterReport | None:
        return getattr(self.controller, "last_report", None)

    @property
    def game_state(self) -> torch.Tensor | None:
        """The first tracker's game state (what the learned parts acted on at the last call)."""
        return self.trackers[0].state


class PolicyController:
    """π_R*(x_e) deployed directly, as in the paper: numpy state batch (B, 8) -> torques (B, 2).
    Reads `tracker`; wrap in `Tracking` (or use `policy_controller`) to have it advanced per call."""

    def __init__(self, solver: ReachAvoidSolver, tracker: GameTracker):
        self.solver, self.tracker = solver, tracker

    def __call__(self, state) -> np.ndarray:
        self.tracker.require(state)
        return self.solver.robot_policy(self.tracker.require_finite("the learned policy")).double().numpy()


class LearnedValueFilter:
    """A SafetyFilter: keep the nominal torque while Q(x_e, u_nom, worst admissible u_H) <= threshold,
    else use the learned reach-avoid policy. The worst u_H is the trained adversary's, projected
    into the game's admissible box at x_e (the inferred bound for SLIDE)."""

    def __init__(self, solver: ReachAvoidSolver, tracker: GameTracker, config: ValueFilterConfig = ValueFilterConfig()):
        self.solver, self.tracker, self.config = solver, tracker, config
        self.low = solver.robot_low.double().numpy()
        self.high = solver.robot_high.double().numpy()

    def filter(self, state, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        """Rows whose observation holds NaN have no value and no fallback torque (the networks run on
        the other rows only): NaN for both, so the inner filter takes its emergency torque (the box
        centre), reported as failed."""
        self.tracker.require(state)
        good = torch.as_tensor(~self.tracker.nonfinite())
        obs = self.tracker.observation()[good]
        low, high = self.tracker.adversary_box()
        u_adv = self.solver.adversary_policy(obs, low[good], high[good])

        def value(_, u):
            q = np.full(good.shape[0], np.nan)
            u = torch.as_tensor(u, dtype=torch.float32)[good]
            q[good.numpy()] = self.solver.value(obs, u, u_adv).double().numpy()
            return q

        def fallback(_):
            a = np.full((good.shape[0], self.low.size), np.nan)
            a[good.numpy()] = self.solver.robot_policy(obs).double().numpy()
            return a

        inner = ValueThresholdFilter(value, fallback, self.low, self.high, self.config)
        action, report = inner.filter(np.asarray(state, dtype=float), nominal)
        return action, _report_nonfinite(report, ~good.numpy())


class RolloutShieldFilter:
    """A SafetyFilter: keep the nominal torque while a `horizon_s` imagined rollout stays collision-free.

    The rollout starts with the torque under test, then follows the learned robot policy against the
    trained adversary, projected into the game's admissible box at the current state (the inferred
    bound for SLIDE). The belief and the box are held at their current values over the imagined
    horizon (re-running the predictor and the nominal plan per imagined step would cost that many
    predictor calls), and the physics is the scene's own, stepped as training steps it (`ArmGame`
    compiled to C: the torch step's numbers to rounding, without its per-op cost at small
    batches). A rollout that diverges (non-finite states) counts as failing. Where the nominal
    rollout fails, the candidate torque closest to the nominal whose rollout is clear is used (see
    RolloutShield)."""

    def __init__(
        self,
        solver: ReachAvoidSolver,
        tracker: GameTracker,
        config: RolloutShieldConfig = RolloutShieldConfig(),
        horizon_s: float = 1.0,
    ):
        self.solver, self.tracker = solver, tracker
        dt = tracker.game.scene.config.dt
        if not horizon_s >= dt:
            raise ValueError(f"horizon_s must be at least one control period ({dt} s), got {horizon_s}")
        self.horizon = int(round(horizon_s / dt))
        game = tracker.game
        self._physics = ArmGame(game.scene.config, failure_buffer=game.failure_buffer, jit=True)
        self.shield = RolloutShield(
            self._imagine, solver.robot_low.double().numpy(), solver.robot_high.double().numpy(), config
        )
        self._context: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None = None

    @torch.no_grad()
    def imagined_margin(
        self, x: torch.Tensor, u_first: torch.Tensor, belief: torch.Tensor, low: torch.Tensor, high: torch.Tensor
    ) -> torch.Tensor:
        """(K,) the largest failure margin along the imagined rollout from joint states x (K, 8);
        +inf for a rollout that leaves the finite numbers (it counts as failing)."""
        physics = self._physics
        diverged = ~torch.isfinite(x).all(dim=1)
        x = torch.where(diverged[:, None], torch.zeros_like(x), x)  # a placeholder the policy can read
        worst = physics.failure_margin(x).double()
        for k in range(self.horizon):
            obs = clamp_observation(torch.cat([physics.observe(x), belief], dim=1))  # a NaN belief diverges
            u_r = u_first if k == 0 else self.solver.robot_policy(obs).double()
            x = physics.step(x, u_r, self.solver.adversary_policy(obs, low, high).double())
            diverged |= ~torch.isfinite(x).all(dim=1)
            x = torch.where(diverged[:, None], torch.zeros_like(x), x)
            worst = torch.maximum(worst, physics.failure_margin(x).double())
        return torch.where(diverged | ~torch.isfinite(worst), torch.full_like(worst, float("inf")), worst)

    def _imagine(self, state: np.ndarray, u_first: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Margins of the rollouts of batch items `rows`; +inf (failing) for items whose belief is NaN,
        which are not imagined (the policy cannot act on them)."""
        assert self._context is not None  # set by _shield around the shield's call, which calls this
        belief, low, high, bad = (t[torch.as_tensor(rows)] for t in self._context)
        out = torch.full((len(rows),), float("inf"), dtype=torch.float64)
        good = ~bad
        if good.any():
            x = torch.as_tensor(state, dtype=torch.float64)[good]
            out[good] = self.imagined_margin(x, torch.as_tensor(u_first)[good], belief[good], low[good], high[good])
        return out.numpy()

    def _shield(self, state, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        obs = self.tracker.observation()
        low, high = self.tracker.adversary_box()
        bad = self.tracker.nonfinite()
        self._context = (obs[:, OBS_DIM:], low, high, torch.as_tensor(bad))
        try:
            action, report = self.shield.filter(np.asarray(state, dtype=float), nominal)
        finally:
            self._context = None
        return action, _report_nonfinite(report, bad)

    def filter(self, state, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        self.tracker.require(state)
        return self._shield(state, nominal)


class ShieldedPolicyController(RolloutShieldFilter):
    """π_R*(x_e) with its own rollout shield: the policy's torque is the nominal one."""

    last_report: FilterReport | None = None

    def __call__(self, state) -> np.ndarray:
        self.tracker.require(state)
        nominal = self.solver.robot_policy(self.tracker.require_finite("the shielded policy")).double().numpy()
        action, self.last_report = self._shield(state, nominal)
        return action


def policy_controller(solver: ReachAvoidSolver, game) -> Tracking:
    """π_R* as a self-contained controller: its own tracker, advanced once per call."""
    tracker = GameTracker(game)
    return Tracking(PolicyController(solver, tracker), tracker)


def shielded_policy_controller(
    solver: ReachAvoidSolver, game, config: RolloutShieldConfig = RolloutShieldConfig()
) -> Tracking:
    """π_R* behind its own rollout shield, self-contained (its own tracker, advanced once per call)."""
    tracker = GameTracker(game)
    return Tracking(ShieldedPolicyController(solver, tracker, config), tracker)


__all__ = [
    "GameTracker",
    "Tracking",
    "PolicyController",
    "LearnedValueFilter",
    "RolloutShieldFilter",
    "ShieldedPolicyController",
    "policy_controller",
    "shielded_policy_controller",
]
