"""The tabletop scene as a two-player reach-avoid game for the solver (`slide.reach_avoid`).

The robot arm is the minimising player; the human arm is the adversary whose torques are the
disturbance. `ArmGame` is the physical game of Robust-RA: the adversary may take any torque in the
human's full box. The belief-space games of Marginal-RA and SLIDE extend it (`belief_games.py`).
States are the scene's float64 joint states; observations and margins are float32 for the networks.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch

from safefilters.arm import TORCH_OPS, limit_speed

from .config import SceneConfig
from .scene import OBS_DIM, STATE_DIM, CompiledSceneStep, Scene

Tensor = torch.Tensor
# rejection-sampling candidates per reset state and round: a training step resets a few envs, and
# one round of 8 candidates costs far less than the several rounds of one (measured in bench)
RESET_OVERSAMPLE = 8


@dataclass(frozen=True)
class ResetConfig:
    """Training start states: a mix of the evaluation distribution and broader coverage.

    The evaluation starts arms at rest near their own table edge; the value must also be right at
    the states a policy visits later (arms deep in the table, moving), so a share of resets is
    drawn from collision-free configurations anywhere with random joint velocities.
    """

    broad_share: float = 0.5
    broad_velocity_std: float = 1.0  # rad/s
    broad_max_depth: float = 0.7  # m: how far into the table broad starts may reach


class ArmGame:
    """Robust-RA: the 24-D physical game with the adversary in the human's full torque box."""

    obs_dim = OBS_DIM
    robot_action_dim = 2
    adversary_action_dim = 2

    def __init__(self, scene_config: SceneConfig = SceneConfig(), reset: ResetConfig = ResetConfig(),
                 failure_buffer: float = 0.0, jit: bool = False):
        """`failure_buffer` (m) counts arms closer than this as failed in the game (g = buffer −
        capsule distance), so a policy learns to keep that clearance; the scene's own collision
        test, which every evaluation uses, is unchanged. `jit` steps the scene through one CasADi
        Function compiled to C (training: same numbers to rounding, several times faster)."""
        if not (failure_buffer >= 0 and math.isfinite(failure_buffer)):
            raise ValueError(f"failure_buffer must be a finite distance >= 0 (m), got {failure_buffer}")
        self.scene = Scene(scene_config)
        self.reset_config = reset
        self.failure_buffer = float(failure_buffer)
        self.max_steps = scene_config.steps
        self._broad_scene = Scene(_broad(scene_config, reset))
        self._step = CompiledSceneStep(scene_config) if jit else self.scene.step

    def config_dict(self) -> dict:
        return {"game": type(self).__name__, "scene": self.scene.config.to_dict(), "reset": asdict(self.reset_config),
                "failure_buffer": self.failure_buffer}

    def robot_box(self) -> tuple[Tensor, Tensor]:
        return self.scene.robot_low.float(), self.scene.robot_high.float()

    def adversary_full_box(self) -> tuple[Tensor, Tensor]:
        return self.scene.human_low.float(), self.scene.human_high.float()

    def reset(self, n: int, generator: torch.Generator) -> Tensor:
        c = self.reset_config
        broad = torch.rand(n, generator=generator) < c.broad_share
        x = self.scene.sample_initial_states(n, generator, RESET_OVERSAMPLE)
        if self.scene.config.init_human_lead[1] > 0:  # the same head start as evaluation and data
            goals = torch.randint(self.scene.config.n_objects, (n,), generator=generator)
            x = self.scene.lead_human(x, goals, generator)
        nb = int(broad.sum())
        if nb:
            xb = self._broad_scene.sample_initial_states(nb, generator, RESET_OVERSAMPLE)
            xb[:, [2, 3, 6, 7]] = c.broad_velocity_std * torch.randn(nb, 4, generator=generator, dtype=xb.dtype)
            for arm, cols in ((self.scene.robot, [2, 3]), (self.scene.human, [6, 7])):  # reachable speeds only
                xb[:, cols] = limit_speed(xb[:, cols], arm.speed_limit, TORCH_OPS)
            x[broad] = xb
        return x

    def step(self, state: Tensor, u_robot: Tensor, u_adv: Tensor) -> Tensor:
        return self._step(state, u_robot.double(), u_adv.double())

    def observe(self, state: Tensor) -> Tensor:
        return self.scene.observe(state[:, :STATE_DIM]).float()

    def target_margin(self, state: Tensor) -> Tensor:
        return self.scene.target_margin(state[:, :STATE_DIM]).float()

    def failure_margin(self, state: Tensor) -> Tensor:
        return (self.scene.failure_margin(state[:, :STATE_DIM]) + self.failure_buffer).float()

    def track(self, state: Tensor | None, x: Tensor) -> Tensor:
        """The game state at deployment after observing joint state x (the physical game: x itself)."""
        return x

    def adversary_box(self, state: Tensor) -> tuple[Tensor, Tensor]:
        lo, hi = self.adversary_full_box()
        n = state.shape[0]
        return lo.expand(n, -1), hi.expand(n, -1)


def _broad(c: SceneConfig, r: ResetConfig) -> SceneConfig:
    from dataclasses import replace

    return replace(c, init_max_depth=r.broad_max_depth, init_shoulder=(0.0, math.pi), init_elbow=(-2.8, 2.8),
                   init_clearance=0.0)
