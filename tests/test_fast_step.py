"""The compiled game step (ArmGame / BeliefGame with jit: step, observation, margins and end
effectors in one CasADi call) against the torch game on random batches: the same states,
observations, margins and adversary bounds to rounding."""

from __future__ import annotations

import pytest
import torch

from slide.belief_games import BeliefGame
from slide.config import SceneConfig
from slide.games import ArmGame
from slide.predictors import BehaviorPredictor, PredictorConfig
from slide.scene import STATE_DIM

SCENES = {"default": SceneConfig()}
try:  # the speed-limited and viscous-drive scenes compile different functions
    from slide.config import speed_limited_scene, viscous_drive_scene

    SCENES |= {"speed-limited": speed_limited_scene(), "viscous": viscous_drive_scene()}
except ImportError:  # pragma: no cover
    pass


def actions(n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    # beyond the boxes too: the step clips them
    return 50 * torch.rand(n, 2, generator=gen) - 25, 30 * torch.rand(n, 2, generator=gen) - 15


def queries(game, s: torch.Tensor) -> list[torch.Tensor]:
    return [
        game.observe(s),
        game.target_margin(s),
        game.failure_margin(s),
        *game.adversary_box(s),
        *game.end_effectors(s[:, :STATE_DIM]),
    ]


@pytest.mark.parametrize("name", list(SCENES))
def test_compiled_arm_game_steps_as_the_torch_game(name):
    config = SCENES[name]
    ref, fast = ArmGame(config, failure_buffer=0.02), ArmGame(config, failure_buffer=0.02, jit=True)
    gen = torch.Generator().manual_seed(0)
    s = ref.reset(64, gen)
    s[:8] = torch.randn(8, STATE_DIM, generator=gen, dtype=torch.float64) * 2  # anywhere, colliding or not
    for _ in range(3):
        u_r, u_a = actions(64, gen)
        s_ref, s_fast = ref.step(s, u_r, u_a), fast.step(s, u_r, u_a)
        torch.testing.assert_close(s_fast, s_ref, rtol=0, atol=1e-12)
        for a, b in zip(queries(fast, s_fast), queries(ref, s_ref)):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-6 if a.dtype == torch.float32 else 1e-12)
        s = s_ref


def test_compiled_queries_are_not_fooled_by_other_or_modified_states():
    ref, fast = ArmGame(), ArmGame(jit=True)
    gen = torch.Generator().manual_seed(1)
    s = ref.reset(16, gen)
    s2 = fast.step(s, *actions(16, gen))
    other = ref.reset(16, gen)
    torch.testing.assert_close(fast.observe(other), ref.observe(other), rtol=0, atol=1e-6)
    s2[3, 0] += 0.5  # modified in place after the step
    torch.testing.assert_close(fast.failure_margin(s2), ref.failure_margin(s2), rtol=0, atol=1e-6)
    torch.testing.assert_close(fast.observe(s2[:5]), ref.observe(s2[:5]), rtol=0, atol=1e-6)


@pytest.mark.parametrize("kind", ["marginal", "cbp"])
def test_compiled_belief_game_steps_as_the_torch_game(kind):
    """The belief game on the compiled step (and, for SLIDE, the compiled plan's virtual-machine
    twin: the plan's own compiled-vs-VM test is in test_policies): the same history, belief and
    inferred bound."""
    torch.manual_seed(0)
    predictor = BehaviorPredictor(PredictorConfig(kind=kind))
    ref = BeliefGame(predictor)
    fast = BeliefGame(predictor)
    fast_arm = ArmGame(jit=True)  # the compiled queries without compiling the 2 s plan (seconds)
    fast.jit, fast._step_and_query, fast._query = True, fast_arm._step_and_query, fast_arm._query
    gen = torch.Generator().manual_seed(2)
    s = ref.reset(32, gen)
    for _ in range(3):
        u_r, u_a = actions(32, gen)
        s_ref, s_fast = ref.step(s, u_r, u_a), fast.step(s, u_r, u_a)
        torch.testing.assert_close(s_fast, s_ref, rtol=0, atol=1e-12)
        for a, b in zip(queries(fast, s_fast), queries(ref, s_ref)):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
        s = s_ref
