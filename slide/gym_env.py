"""The tabletop game as a Gymnasium environment: the robot acts, a human model plays the other arm.

Registered as ``slide/Tabletop-v0`` on ``import slide``: ``gymnasium.make("slide/Tabletop-v0",
human="influenceable")``. Observation: the 24-D physical state (float32, 12 numbers per arm: cos/sin
of the joint angles, joint speeds, elbow, end effector, end-effector velocity), inside the bounds of
`observation_space`: exact for the angles and positions (each arm's reach), and `max_joint_speed`
(rad/s) for the speeds, an envelope far above what the scene's drives reach (about 2 rad/s for the
default robot). Action: robot torques in its box (N·m, not normalised: wrap in
``gymnasium.wrappers.RescaleAction`` for a learner that wants [-1, 1]). The other arm is a simulated
human (`influenceable`, `stubborn`, `adversarial`) or any callable ``(state (1, 8)) -> torques (1, 2)``,
e.g. a learned adversary.

Episodes: terminated at a collision (g > 0) or when the robot reaches an object (l <= 0, without a
collision), truncated at the scene's time limit; `step` after either raises (call `reset`). Reward is
sparse: +1 reached, -1 collision, 0 otherwise. `info` has the reach-avoid margins `l` and `g`,
`collision` and `reached`, and `human_goal` for a simulated human.

Invalid steps: a human torque or a next state that is not finite, or a next state outside the
observation bounds, ends the episode (terminated) as a failure: `info["invalid"]` says why,
`collision` is True (the environment cannot show that the step was safe, so it never counts as
collision-free), reward -1, `l` and `g` are NaN, and the state is held at the last valid one, whose
observation is returned (so every observation lies in `observation_space`).

Rendering: ``render_mode="rgb_array"`` returns an (H, W, 3) uint8 frame (`slide.render`): both arms as
capsules, the objects, the human's current goal ringed, and the robot's belief if one is set with
`set_belief`. ``"human"`` draws the same picture in a matplotlib window after each reset and step; on a
non-interactive backend (a headless machine: Agg) it draws into the figure and shows nothing.
`filter_state()` returns the (1, 8) joint state the arm safety filters take (`safefilters.gym`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch

from safefilters.interface import check_number

from . import ENV_ID
from .config import SceneConfig
from .humans import SimulatedHuman, check_human_kind
from .rollout import episode_events
from .scene import Scene

if TYPE_CHECKING:
    from .render import SceneArtist

__all__ = ["TabletopEnv", "ENV_ID", "observation_bounds"]

# matplotlib backends that cannot show a window: "human" rendering draws but never pauses on them
_HEADLESS_BACKENDS = ("agg", "pdf", "ps", "svg", "pgf", "cairo", "template")


def observation_bounds(scene: Scene, max_joint_speed: float) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float64 of the 24-D observation: cos/sin in [-1, 1], joint speeds within
    ±max_joint_speed, elbow and end effector within each arm's reach of its base, end-effector
    velocity within (l1 + 2 l2) max_joint_speed per axis (|ω1 l1| + |(ω1 + ω2) l2|)."""
    halves = []
    for arm in (scene.config.robot, scene.config.human):
        (l1, l2), base = arm.link_lengths, np.asarray(arm.base, dtype=float)
        reach = l1 + l2 + 1e-6  # a micrometre for the rounding of the forward kinematics
        halves.append(
            (
                np.r_[-np.ones(4), -max_joint_speed * np.ones(2), base - l1 - 1e-6, base - reach],
                np.r_[np.ones(4), max_joint_speed * np.ones(2), base + l1 + 1e-6, base + reach],
                (l1 + 2 * l2) * max_joint_speed,
            )
        )
    low = np.concatenate([np.r_[lo, -v, -v] for lo, _, v in halves])
    high = np.concatenate([np.r_[hi, v, v] for _, hi, v in halves])
    return low, high


class TabletopEnv(gym.Env):
    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(
        self,
        human: str | Callable[[torch.Tensor], torch.Tensor] = "influenceable",
        scene_config: SceneConfig = SceneConfig(),
        render_mode: str | None = None,
        max_joint_speed: float = 100.0,
        frame_size: tuple[int, int] = (480, 400),
    ):
        """`max_joint_speed` (rad/s) bounds the observed joint speeds (a state beyond it is invalid);
        `frame_size` is the rendered frame's (width, height) in pixels."""
        if isinstance(human, str):
            check_human_kind(human)
        elif not callable(human):
            raise ValueError(f"human must be one of the simulated kinds or a callable, got {human!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        check_number("max_joint_speed", max_joint_speed, 0.0, strict_low=True)
        if len(frame_size) != 2 or not all(isinstance(s, int) and s >= 16 for s in frame_size):
            raise ValueError(f"frame_size must be (width, height), integers >= 16 pixels, got {frame_size!r}")
        self.scene = Scene(scene_config)
        self.human_model = human
        self.render_mode, self.frame_size = render_mode, tuple(frame_size)
        hi = self.scene.robot_high.numpy().astype(np.float32)
        self.action_space = gym.spaces.Box(-hi, hi, dtype=np.float32)
        low, high = observation_bounds(self.scene, float(max_joint_speed))
        self.observation_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self._x: torch.Tensor | None = None
        self._human: SimulatedHuman | None = None
        self._t, self._done = 0, False
        self._belief: np.ndarray | None = None
        self._fig: Any = None  # the matplotlib Figure, made at the first render
        self._artist: SceneArtist | None = None

    def _state(self, what: str) -> torch.Tensor:
        if self._x is None:
            raise RuntimeError(f"call reset() before {what}()")
        return self._x

    def _obs(self, x: torch.Tensor | None = None) -> np.ndarray:
        return self.scene.observe(self._state("step") if x is None else x)[0].numpy().astype(np.float32)

    def _info(self) -> dict[str, Any]:
        x = self._state("step")
        failure, target = self.scene.failure_margin(x), self.scene.target_margin(x)
        hit, reached = episode_events(failure, target, torch.ones(1, dtype=torch.bool))  # the engine's end
        info = {"l": float(target[0]), "g": float(failure[0]), "collision": bool(hit[0]), "reached": bool(reached[0])}
        if self._human is not None:
            info["human_goal"] = int(self._human.goal[0])
        return info

    def filter_state(self) -> np.ndarray:
        """The current joint state (1, 8) = (q_R, q̇_R, q_H, q̇_H), float64 (a copy): what the arm
        safety filters (SSA, the learned filters) take as their state."""
        return self._state("filter_state").numpy().copy()

    def set_belief(self, belief: np.ndarray | None) -> None:
        """The robot's belief to draw in the next frames: (K, 3) rows (x, y, weight), e.g. a belief
        game's predicted modes; None draws none."""
        self._belief = None if belief is None else np.asarray(belief, dtype=float).reshape(-1, 3).copy()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        gen = torch.Generator().manual_seed(int(self.np_random.integers(2**31)))
        self._x, goal = self.scene.sample_starts(1, gen)
        self._t, self._done = 0, False
        if isinstance(self.human_model, str):
            self._human = SimulatedHuman(self.scene, self.human_model, goal, gen)
        if self.render_mode == "human":
            self.render()
        return self._obs(), self._info()

    def _human_torque(self, x: torch.Tensor) -> torch.Tensor:
        if self._human is not None:
            return self._human.act(x)
        assert not isinstance(self.human_model, str)  # a simulated kind always has its SimulatedHuman
        u = torch.as_tensor(self.human_model(x.clone()), dtype=torch.float64)
        if u.shape != (1, 2):
            raise ValueError(f"the human callable must return torques of shape (1, 2), got {tuple(u.shape)}")
        return u

    def _invalid(self, x_next: torch.Tensor, u_h: torch.Tensor) -> tuple[str | None, np.ndarray | None]:
        """Why the step cannot be simulated or observed faithfully (or None), and the next state's
        observation where it was computed."""
        if not torch.isfinite(u_h).all():
            return "the human's torque is not finite", None
        if not torch.isfinite(x_next).all():
            return "the next state is not finite", None
        obs = self._obs(x_next)
        if not self.observation_space.contains(obs):
            return "the next state is outside the observation bounds (joint speed above max_joint_speed)", obs
        return None, obs

    def step(self, action):
        x = self._state("step")
        if self._done:
            raise RuntimeError("the episode has ended (terminated or truncated): call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(1, -1)
        if a.shape != (1, 2) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 2 finite torques, got {action!r}")
        u_r, u_h = torch.from_numpy(a), self._human_torque(x)
        x_next = self.scene.step(x, u_r, u_h)
        self._t += 1
        reason, obs = self._invalid(x_next, u_h)
        if reason is not None:  # held at the last valid state; a failure, never collision-free
            self._done = True
            info = {"l": float("nan"), "g": float("nan"), "collision": True, "reached": False, "invalid": reason}
            return self._obs(), -1.0, True, False, info
        if self._human is not None:
            self._human.observe(x, u_r, x_next=x_next)
        self._x = x_next
        info = self._info()
        terminated = info["collision"] or info["reached"]
        reward = 1.0 if info["reached"] else (-1.0 if info["collision"] else 0.0)
        truncated = self._t >= self.scene.config.steps and not terminated
        self._done = bool(terminated or truncated)
        if self.render_mode == "human":
            self.render()
        return obs, reward, bool(terminated), bool(truncated), info

    def _draw(self) -> SceneArtist:
        from .render import SceneArtist, offscreen_figure

        x = self._state("render")
        if self._artist is None:
            w, h = self.frame_size
            if self.render_mode == "human":
                import matplotlib.pyplot as plt

                self._fig = plt.figure(figsize=(w / 100, h / 100), dpi=100)
            else:
                self._fig = offscreen_figure(w, h)
            self._artist = SceneArtist(self._fig.add_subplot(), self.scene)
            self._fig.tight_layout()
        goal = None if self._human is None else int(self._human.goal[0])
        title = f"t = {self._t * self.scene.config.dt:.1f} s" + ("" if goal is None else f", human goal {goal}")
        self._artist.update(x[0].numpy(), goal, self._belief, title=title)
        return self._artist

    def render(self):
        """rgb_array: the frame (H, W, 3) uint8; human: draws the window (None); no render_mode: None."""
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode: pass render_mode='rgb_array' or 'human'")
            return None
        artist = self._draw()
        if self.render_mode == "rgb_array":
            return artist.frame()
        import matplotlib
        import matplotlib.pyplot as plt

        self._fig.canvas.draw_idle()
        if matplotlib.get_backend().lower() not in _HEADLESS_BACKENDS:
            plt.pause(1.0 / self.metadata["render_fps"])
        return None

    def close(self):
        if self._fig is not None and self.render_mode == "human":
            import matplotlib.pyplot as plt

            plt.close(self._fig)
        self._fig = self._artist = None
