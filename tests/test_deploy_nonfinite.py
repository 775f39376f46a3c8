"""Deployment never turns a NaN belief into a number: the policy refuses to act on it, and the learned
filters report its rows (failed, fallback used, intervened) with a finite torque in the box."""

import numpy as np
import pytest
import torch

from safefilters.interface import STATUS_FAILED
from slide.belief_games import BeliefGame
from slide.deploy import GameTracker, LearnedValueFilter, RolloutShieldFilter, policy_controller
from slide.predictors import BehaviorPredictor, PredictorConfig
from slide.reach_avoid.solver import ReachAvoidSolver, SolverConfig

TINY = SolverConfig(hidden=16, depth=1, n_envs=4, buffer_size=256, learning_starts=8, batch_size=8)
LIMIT = 20.0  # the robot's torque limit (N m) in the default scene


@pytest.fixture
def belief():
    torch.manual_seed(0)
    game = BeliefGame(BehaviorPredictor(PredictorConfig(kind="cbp")))
    return ReachAvoidSolver(game, TINY), game


def _nan_belief_in_row(game, monkeypatch, row: int) -> None:
    """The predictor's belief goes NaN for one row at run time (the bound stays as it was)."""
    inner = game._predict

    def predict(state):
        b, lo, hi = inner(state)
        b = b.clone()
        b[row] = float("nan")
        return b, lo, hi

    monkeypatch.setattr(game, "_predict", predict)


def test_a_belief_that_goes_nan_at_run_time_is_reported_by_both_learned_filters(belief, scene, monkeypatch):
    solver, game = belief
    x = scene.sample_initial_states(4, torch.Generator().manual_seed(1)).numpy()
    nominal = np.full((4, 2), 3.0)
    _nan_belief_in_row(game, monkeypatch, row=2)
    for make in (lambda t: LearnedValueFilter(solver, t), lambda t: RolloutShieldFilter(solver, t, horizon_s=0.2)):
        tracker = GameTracker(game)
        tracker.update(x)
        np.testing.assert_array_equal(tracker.nonfinite(), [False, False, True, False])
        assert torch.isnan(tracker.observation()[2]).any()  # kept NaN, not replaced by 0
        action, rep = make(tracker).filter(x, nominal)
        assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= LIMIT)
        assert rep.solver_status[2] == STATUS_FAILED and rep.fallback_used[2] and rep.intervened[2]
        np.testing.assert_array_equal(rep.extras["nonfinite_observation"], [False, False, True, False])
        assert STATUS_FAILED not in set(rep.solver_status[[0, 1, 3]])


def test_the_policy_refuses_a_nan_belief_naming_the_rows(belief, scene, monkeypatch):
    solver, game = belief
    x = scene.sample_initial_states(3, torch.Generator().manual_seed(2)).numpy()
    with torch.no_grad():  # the predictor's weights set to NaN in memory: every row's belief is NaN
        for p in game.predictor.parameters():
            p.fill_(float("nan"))
    with pytest.raises(ValueError, match=r"rows \[0, 1, 2\] holds NaN .*refusing to act"):
        policy_controller(solver, game)(x)
