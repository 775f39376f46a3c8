"""Deploying trained reach-avoid policies on the scene: directly, or as a value-threshold filter.

Both keep the game state (for the belief games, the 1 s end-effector history the predictor reads)
up to date from the joint states they are shown, once per call; `reset(batch)` starts a new batch.
"""
from __future__ import annotations

import numpy as np
import torch

from safefilters.interface import FilterReport
from safefilters.value_filter import ValueFilterConfig, ValueThresholdFilter

from .reach_avoid.solver import ReachAvoidSolver
from .scene import check_state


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
