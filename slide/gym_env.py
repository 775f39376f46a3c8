"""The tabletop game as a Gymnasium environment: the robot acts, a human model plays the other arm.

Observation: the 24-D physical state (float32). Action: robot torques in its box. The other arm is a
simulated human (`influenceable`, `stubborn`, `adversarial`) or any callable `(state (1, 8)) ->
torques (1, 2)`, e.g. a learned adversary. The episode terminates at a collision or when the robot
reaches an object, and is truncated at the scene's time limit. Reward is sparse (+1 reached,
−1 collision, 0 otherwise); `info` carries the reach-avoid margins `l` and `g` for libraries that
learn reach-avoid values directly.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from .config import SceneConfig
from .humans import SimulatedHuman, check_human_kind
from .scene import OBS_DIM, Scene


class TabletopEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(
        self,
        human: str | Callable[[torch.Tensor], torch.Tensor] = "influenceable",
        scene_config: SceneConfig = SceneConfig(),
    ):
        self.scene = Scene(scene_config)
        if isinstance(human, str):
            check_human_kind(human)
        self.human_model = human
        hi = self.scene.robot_high.numpy().astype(np.float32)
        self.action_space = gym.spaces.Box(-hi, hi, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), dtype=np.float32)
        self._x: torch.Tensor | None = None
        self._human: SimulatedHuman | None = None
        self._t = 0

    def _obs(self) -> np.ndarray:
        return self.scene.observe(self._x)[0].numpy().astype(np.float32)

    def _info(self) -> dict[str, Any]:
        info = {"l": float(self.scene.target_margin(self._x)[0]), "g": float(self.scene.failure_margin(self._x)[0])}
        if self._human is not None:
            info["human_goal"] = int(self._human.goal[0])
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        gen = torch.Generator().manual_seed(int(self.np_random.integers(2**31)))
        self._x, goal = self.scene.sample_starts(1, gen)
        self._t = 0
        if isinstance(self.human_model, str):
            self._human = SimulatedHuman(self.scene, self.human_model, goal, gen)
        return self._obs(), self._info()

    def step(self, action):
        if self._x is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(1, -1)
        if a.shape != (1, 2) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 2 finite torques, got {action!r}")
        u_r = torch.from_numpy(a)
        u_h = self._human.act(self._x) if self._human is not None else torch.as_tensor(self.human_model(self._x))
        x_prev = self._x
        self._x = self.scene.step(self._x, u_r, u_h)
        if self._human is not None:
            self._human.observe(x_prev, u_r, x_next=self._x)
        self._t += 1
        info = self._info()
        collided, reached = info["g"] > 0, info["l"] <= 0 and info["g"] <= 0
        reward = 1.0 if reached else (-1.0 if collided else 0.0)
        truncated = self._t >= self.scene.config.steps and not (collided or reached)
        return self._obs(), reward, bool(collided or reached), bool(truncated), info
