"""Deployed learned policies read one explicit game tracker, advanced once per control step."""

import numpy as np
import pytest
import torch

from safefilters.interface import Filtered, chain
from slide.belief_games import BeliefGame
from slide.deploy import (
    GameTracker,
    LearnedValueFilter,
    PolicyController,
    RolloutShieldFilter,
    Tracking,
    policy_controller,
    shielded_policy_controller,
)
from slide.predictors import BehaviorPredictor, PredictorConfig
from slide.reach_avoid.solver import ReachAvoidSolver, SolverConfig

TINY = SolverConfig(hidden=16, depth=1, n_envs=4, buffer_size=256, learning_starts=8, batch_size=8)


@pytest.fixture(scope="module")
def belief():
    """An untrained SLIDE-shaped game and solver: the plumbing, not the policy, is under test."""
    torch.manual_seed(0)
    game = BeliefGame(BehaviorPredictor(PredictorConfig(kind="cbp")))
    return ReachAvoidSolver(game, TINY), game


def count_predictions(game, monkeypatch) -> list[int]:
    calls = [0]
    inner = game._predict

    def counted(state):
        calls[0] += 1
        return inner(state)

    monkeypatch.setattr(game, "_predict", counted)
    return calls


def test_the_tracked_history_is_the_game_tracked_once_per_step_by_hand(belief, scene):
    solver, game = belief
    tracker = GameTracker(game)
    ctrl = Tracking(PolicyController(solver, tracker), tracker)
    x = scene.sample_initial_states(5, torch.Generator().manual_seed(0))
    by_hand = None
    for _ in range(4):
        ctrl(x.numpy())
        by_hand = game.track(by_hand, x)
        torch.testing.assert_close(tracker.state, by_hand, rtol=0, atol=0)
        x = scene.step(x, torch.zeros(5, 2), torch.zeros(5, 2))
    assert tracker.steps == 4


def test_two_learned_filters_in_a_chain_share_one_prediction_per_step(belief, scene, monkeypatch):
    solver, game = belief
    tracker = GameTracker(game)
    both = chain(LearnedValueFilter(solver, tracker), RolloutShieldFilter(solver, tracker, horizon_s=0.2))
    ctrl = Tracking(Filtered(lambda s: np.zeros((len(s), 2)), both), tracker)
    calls = count_predictions(game, monkeypatch)
    x = scene.sample_initial_states(6, torch.Generator().manual_seed(1)).numpy()
    ctrl(x)
    # one for the observation's belief, one for the adversary box: at most two, never one per filter
    first = calls[0]
    assert 1 <= first <= 2
    ctrl(x)
    assert calls[0] == 2 * first and tracker.steps == 2


def test_filtering_the_same_state_twice_changes_nothing(belief, scene):
    solver, game = belief
    tracker = GameTracker(game)
    f = LearnedValueFilter(solver, tracker)
    x = scene.sample_initial_states(6, torch.Generator().manual_seed(2)).numpy()
    nominal = np.random.default_rng(0).uniform(-20, 20, (6, 2))
    tracker.update(x)
    before = tracker.state.clone()
    a1, r1 = f.filter(x, nominal)
    a2, r2 = f.filter(x, nominal)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(r1.fallback_used, r2.fallback_used)
    torch.testing.assert_close(tracker.state, before, rtol=0, atol=0)


def test_a_reader_refuses_a_state_the_tracker_was_not_updated_with(belief, scene):
    solver, game = belief
    tracker = GameTracker(game)
    f = LearnedValueFilter(solver, tracker)
    x = scene.sample_initial_states(3, torch.Generator().manual_seed(3)).numpy()
    with pytest.raises(ValueError, match="has not seen this batch"):
        f.filter(x, np.zeros((3, 2)))
    tracker.update(x)
    with pytest.raises(ValueError, match="differs from the one the game tracker was last updated with"):
        f.filter(x + 0.01, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="batch changed from 3 to 2"):
        tracker.update(x[:2])
    tracker.reset()
    tracker.update(x[:2])


@pytest.mark.parametrize("speed", [1e2, 1e3, 1e200])
def test_learned_controllers_stay_finite_and_in_the_box_on_fast_states(belief, scene, speed):
    """A finite but huge joint speed must not crash a learned controller or its shield: the shield's
    imagined rollout diverges there and that counts as failing (a reported fallback), never a crash."""
    solver, game = belief
    x = scene.sample_initial_states(8, torch.Generator().manual_seed(4)).numpy()
    x[0, 2:4] = speed  # one fast row among rows at rest-ish
    for ctrl in (policy_controller(solver, game), shielded_policy_controller(solver, game)):
        u = ctrl(x)
        assert u.shape == (8, 2) and np.all(np.isfinite(u)) and np.all(np.abs(u) <= 20.0)
    rep = ctrl.last_report
    if speed >= 1e200:  # the scene's step overflows: the imagined rollout diverges, so it fails
        assert rep.intervened[0] and rep.fallback_used[0]


def test_non_finite_input_is_a_clear_error(belief, scene):
    solver, game = belief
    x = scene.sample_initial_states(2, torch.Generator().manual_seed(5)).numpy()
    x[1, 0] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        policy_controller(solver, game)(x)


def test_the_imagined_rollout_is_the_scene_stepped_in_torch(belief, scene):
    """The shield imagines with the compiled physics; written out here with `Scene.step` and the
    torch margins, the worst failure margin along each rollout is the same to rounding."""
    solver, game = belief
    shield = RolloutShieldFilter(solver, GameTracker(game), horizon_s=0.5)
    gen = torch.Generator().manual_seed(8)
    x0 = scene.sample_initial_states(6, gen)
    x0[:, [2, 3, 6, 7]] += torch.randn(6, 4, generator=gen, dtype=x0.dtype)
    u0 = 20 * (2 * torch.rand(6, 2, generator=gen, dtype=x0.dtype) - 1)
    belief_obs = torch.randn(6, game.obs_dim - 24, generator=gen)
    low, high = (t.expand(6, 2) for t in game.adversary_full_box())
    x, worst = x0.clone(), scene.failure_margin(x0)
    for k in range(shield.horizon):
        obs = torch.cat([scene.observe(x).float(), belief_obs], dim=1)
        u_r = u0 if k == 0 else solver.robot_policy(obs).double()
        x = scene.step(x, u_r, solver.adversary_policy(obs, low, high).double())
        worst = torch.maximum(worst, scene.failure_margin(x))
    got = shield.imagined_margin(x0, u0, belief_obs, low, high)
    torch.testing.assert_close(got, worst.double(), rtol=0, atol=1e-5)
