"""Deploying trained reach-avoid policies on the scene: directly, as a value-threshold filter, or
shielded by imagined rollouts of their own game.

Each keeps the game state (for the belief games, the 1 s end-effector history the predictor reads)
up to date from the joint states they are shown, once per call; `reset(batch)` starts a new batch.
"""
from __future__ import annotations

import numpy as np
import torch

from safefilters.interface import FilterReport
from safefilters.rollout_shield import RolloutShield, RolloutShieldConfig
from safefilters.value_filter import ValueFilterConfig, ValueThresholdFilter

from .reach_avoid.solver import ReachAvoidSolver
from .scene import OBS_DIM, check_state


class _Tracked:
    """The game state of a deployed policy, advanced once per observed joint-state batch."""

    def __init__(self, solver: ReachAvoidSolver, game):
        self.solver, self.game = solver, game
        self._state = None

    def reset(self, batch: int) -> None:
        self._state = None

    @property
    def game_state(self) -> torch.Tensor | None:
        """The game state of the last observed batch (None before the first call)."""
        return self._state

    def observe(self, state) -> tuple[torch.Tensor, torch.Tensor]:
        x = check_state(state)
        if self._state is not None and self._state.shape[0] != x.shape[0]:
            raise ValueError(f"batch changed from {self._state.shape[0]} to {x.shape[0]} rows; call reset() first")
        self._state = self.game.track(self._state, x)
        return self._state, self.game.observe(self._state)


class PolicyController(_Tracked):
    """π_R*(x_e) deployed directly, as in the paper: numpy state batch (B, 8) -> torques (B, 2)."""

    def __call__(self, state) -> np.ndarray:
        _, obs = self.observe(state)
        return self.solver.robot_policy(obs).double().numpy()


class LearnedValueFilter(_Tracked):
    """A SafetyFilter: keep the nominal torque while Q(x_e, u_nom, worst admissible u_H) <= threshold,
    else use the learned reach-avoid policy. The worst u_H is the trained adversary's, projected
    into the game's admissible box at x_e (the inferred bound for SLIDE)."""

    def __init__(self, solver: ReachAvoidSolver, game, config: ValueFilterConfig = ValueFilterConfig()):
        super().__init__(solver, game)
        self.config = config
        self.low = solver.robot_low.double().numpy()
        self.high = solver.robot_high.double().numpy()

    def filter(self, state, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        game_state, obs = self.observe(state)
        lo, hi = self.game.adversary_box(game_state)
        u_adv = self.solver.adversary_policy(obs, lo, hi)

        def value(_, u):
            return self.solver.value(obs, torch.as_tensor(u, dtype=torch.float32), u_adv).double().numpy()

        def fallback(_):
            return self.solver.robot_policy(obs).double().numpy()

        inner = ValueThresholdFilter(value, fallback, self.low, self.high, self.config)
        return inner.filter(np.asarray(state, dtype=float), nominal)


class RolloutShieldFilter(_Tracked):
    """A SafetyFilter: keep the nominal torque while a `horizon_s` imagined rollout stays collision-free.

    The rollout starts with the torque under test, then follows the learned robot policy against the
    trained adversary, projected into the game's admissible box at the current state (the inferred
    bound for SLIDE). The belief and the box are held at their current values over the imagined
    horizon (re-running the predictor and the nominal plan per imagined step would cost that many
    predictor calls), and the physics is the scene's own. Where the nominal rollout fails, the
    candidate torque closest to the nominal whose rollout is clear is used (see RolloutShield)."""

    def __init__(self, solver: ReachAvoidSolver, game, config: RolloutShieldConfig = RolloutShieldConfig(),
                 horizon_s: float = 1.0):
        super().__init__(solver, game)
        dt = game.scene.config.dt
        if not horizon_s >= dt:
            raise ValueError(f"horizon_s must be at least one control period ({dt} s), got {horizon_s}")
        self.horizon = int(round(horizon_s / dt))
        self.shield = RolloutShield(self._imagine, solver.robot_low.double().numpy(),
                                    solver.robot_high.double().numpy(), config)
        self._context: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None

    @torch.no_grad()
    def imagined_margin(self, x: torch.Tensor, u_first: torch.Tensor, belief: torch.Tensor,
                        low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
        """(K,) the largest failure margin along the imagined rollout from joint states x (K, 8)."""
        scene, game = self.game.scene, self.game
        worst = game.failure_margin(x).double()
        for k in range(self.horizon):
            obs = torch.cat([scene.observe(x).float(), belief], dim=1)
            u_r = u_first if k == 0 else self.solver.robot_policy(obs).double()
            x = scene.step(x, u_r, self.solver.adversary_policy(obs, low, high).double())
            worst = torch.maximum(worst, game.failure_margin(x).double())
        return worst

    def _imagine(self, state: np.ndarray, u_first: np.ndarray, rows: np.ndarray) -> np.ndarray:
        belief, low, high = (t[torch.as_tensor(rows)] for t in self._context)
        return self.imagined_margin(torch.as_tensor(state, dtype=torch.float64), torch.as_tensor(u_first),
                                    belief, low, high).numpy()

    def _shield(self, state: np.ndarray, game_state: torch.Tensor, obs: torch.Tensor,
                nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        low, high = self.game.adversary_box(game_state)
        self._context = (obs[:, OBS_DIM:], low, high)
        try:
            return self.shield.filter(np.asarray(state, dtype=float), nominal)
        finally:
            self._context = None

    def filter(self, state, nominal: np.ndarray) -> tuple[np.ndarray, FilterReport]:
        game_state, obs = self.observe(state)
        return self._shield(state, game_state, obs, nominal)


class ShieldedPolicyController(RolloutShieldFilter):
    """π_R*(x_e) with its own rollout shield: the policy's torque is the nominal one (one game update per call)."""

    last_report: FilterReport | None = None

    def __call__(self, state) -> np.ndarray:
        game_state, obs = self.observe(state)
        nominal = self.solver.robot_policy(obs).double().numpy()
        action, self.last_report = self._shield(state, game_state, obs, nominal)
        return action
