"""The Gymnasium environment passes gymnasium's own checker and follows the batched scene exactly."""

import numpy as np
import torch
from gymnasium.utils.env_checker import check_env

from slide.gym_env import TabletopEnv
from slide.scene import Scene


def test_passes_check_env():
    check_env(TabletopEnv("influenceable"), skip_render_check=True)


def test_steps_margins_and_episode_end_follow_the_scene():
    """Replayed with the batched scene and the same (scripted) human torques, the environment's
    observations and margins match step for step; it terminates exactly at the first collision or
    reach, and otherwise truncates exactly at the scene's step count, never before."""
    scene = Scene()
    for seed in range(6):
        human = lambda x: torch.full((1, 2), 3.0, dtype=torch.float64)  # noqa: E731  a steady push
        env = TabletopEnv(human)
        obs, info = env.reset(seed=seed)
        x = env._x.clone()  # the start state, replayed independently below
        u = np.array([6.0, -4.0], np.float32)
        for t in range(1, scene.config.steps + 1):
            obs, r, term, trunc, info = env.step(u)
            x = scene.step(x, torch.from_numpy(u.astype(np.float64))[None], human(x))
            np.testing.assert_allclose(obs, scene.observe(x)[0].numpy(), rtol=1e-6, atol=1e-6)
            g, l = float(scene.failure_margin(x)[0]), float(scene.target_margin(x)[0])
            assert (info["g"], info["l"]) == (g, l)
            assert term == (g > 0 or l <= 0) and r == (-1.0 if g > 0 else 1.0 if l <= 0 else 0.0)
            assert trunc == (t == scene.config.steps and not term)
            if term or trunc:
                break
        assert t == scene.config.steps or term


def test_bad_actions_are_refused():
    env = TabletopEnv("stubborn")
    env.reset(seed=0)
    for bad in (np.array([np.nan, 0.0]), np.zeros(3)):
        try:
            env.step(bad)
        except ValueError as e:
            assert "2 finite torques" in str(e)
        else:
            raise AssertionError(f"{bad} was accepted")


def test_callable_adversary_has_no_goal():
    env = TabletopEnv(lambda x: torch.zeros(1, 2, dtype=torch.float64))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.ones(2, np.float32))
    assert "human_goal" not in info
