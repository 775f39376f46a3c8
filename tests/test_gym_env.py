"""The Gymnasium environment passes gymnasium's own checker and ends episodes correctly."""
import numpy as np
import torch
from gymnasium.utils.env_checker import check_env

from slide.gym_env import TabletopEnv


def test_passes_check_env():
    check_env(TabletopEnv("influenceable"), skip_render_check=True)


def test_episode_terminates_or_truncates_with_margins():
    env = TabletopEnv("stubborn")
    obs, info = env.reset(seed=3)
    assert obs.shape == (24,) and {"l", "g"} <= set(info)
    for _ in range(200):
        obs, r, term, trunc, info = env.step(np.zeros(2, np.float32))
        if term or trunc:
            break
    assert term or trunc
    if term:
        assert (r == 1.0 and info["l"] <= 0) or (r == -1.0 and info["g"] > 0)


def test_callable_adversary():
    env = TabletopEnv(lambda x: torch.zeros(1, 2, dtype=torch.float64))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.ones(2, np.float32))
    assert "human_goal" not in info
