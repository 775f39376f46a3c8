"""The tabletop scene as a two-player reach-avoid game for the solver (`slide.reach_avoid`).

The robot arm is the minimising player; the human arm is the adversary whose torques are the
disturbance. `ArmGame` is the physical game of Robust-RA: the adversary may take any torque in the
human's full box. The belief-space games of Marginal-RA and SLIDE extend it (`belief_games.py`).
States are the scene's float64 joint states; observations and margins are float32 for the networks.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass
from typing import Any, cast

import casadi as ca
import torch

from safefilters.arm import CASADI_OPS, ArmParams, kinematics, limit_speed
from safefilters.arm_torch import TORCH_OPS
from safefilters.geometry import PARALLEL_SIN2, POINT_LENGTH2

from .casadi_batch import BatchedFunction, build_function
from .config import SceneConfig
from .scene import OBS_DIM, STATE_DIM, Scene, _step_function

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

    def __init__(
        self,
        scene_config: SceneConfig = SceneConfig(),
        reset: ResetConfig = ResetConfig(),
        failure_buffer: float = 0.0,
        jit: bool = False,
    ):
        """`failure_buffer` (m) counts arms closer than this as failed in the game (g = buffer −
        capsule distance), so a policy learns to keep that clearance; the scene's own collision
        test, which every evaluation uses, is unchanged. `jit` steps the scene and evaluates the
        new state's observation, margins and end effectors in one CasADi Function compiled to C
        (training: the torch game's numbers to rounding, tests/test_fast_step.py; `slide bench`)."""
        if not (failure_buffer >= 0 and math.isfinite(failure_buffer)):
            raise ValueError(f"failure_buffer must be a finite distance >= 0 (m), got {failure_buffer}")
        self.scene = Scene(scene_config)
        self.reset_config = reset
        self.failure_buffer = float(failure_buffer)
        self.max_steps = scene_config.steps
        self._broad_scene = Scene(_broad(scene_config, reset))
        # jit: the step and everything a step's caller reads of the new state (observation,
        # margins, end effectors) in one compiled call, remembered for that state (`_derived`)
        self.jit = bool(jit)
        if jit:
            step_fn, query_fn = _compiled_functions(scene_config)
            self._step_and_query, self._query = BatchedFunction(step_fn), BatchedFunction(query_fn)
        self._memo: tuple[Tensor, Tensor] | None = None  # (joint states, their derived quantities)

    def config_dict(self) -> dict:
        return {
            "game": type(self).__name__,
            "scene": self.scene.config.to_dict(),
            "reset": asdict(self.reset_config),
            "failure_buffer": self.failure_buffer,
        }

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
        if not self.jit:
            return self.scene.step(state, u_robot.double(), u_adv.double())
        out = self._step_and_query(state[:, :STATE_DIM], u_robot.double(), u_adv.double())[:, :, 0]
        x = out[:, :STATE_DIM].contiguous()
        self._memo = (x.clone(), out[:, STATE_DIM:].contiguous())
        return x

    def _derived(self, x: Tensor) -> Tensor:
        """Compiled game only: observation (24), -min capsule distance, target margin, robot and
        human end effectors (2 + 2) of joint states x (float64, (n, 30)); the last step's output
        where x holds exactly the states it returned, else one compiled call."""
        if self._memo is not None and self._memo[0].shape == x.shape and torch.equal(self._memo[0], x):
            return self._memo[1]
        out = self._query(x)[:, :, 0]
        self._memo = (x.clone(), out)
        return out

    def observe(self, state: Tensor) -> Tensor:
        if self.jit:
            return self._derived(state[:, :STATE_DIM])[:, :OBS_DIM].float()
        return self.scene.observe(state[:, :STATE_DIM]).float()

    def target_margin(self, state: Tensor) -> Tensor:
        if self.jit:
            return self._derived(state[:, :STATE_DIM])[:, OBS_DIM + 1].float()
        return self.scene.target_margin(state[:, :STATE_DIM]).float()

    def failure_margin(self, state: Tensor) -> Tensor:
        if self.jit:
            return (self._derived(state[:, :STATE_DIM])[:, OBS_DIM] + self.failure_buffer).float()
        return (self.scene.failure_margin(state[:, :STATE_DIM]) + self.failure_buffer).float()

    def end_effectors(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Robot and human end-effector positions (n, 2) each of joint states x (float64)."""
        if self.jit:
            d = self._derived(x[:, :STATE_DIM])
            return d[:, OBS_DIM + 2 : OBS_DIM + 4], d[:, OBS_DIM + 4 : OBS_DIM + 6]
        return self.scene.end_effectors(x)

    def track(self, state: Tensor | None, x: Tensor) -> Tensor:
        """The game state at deployment after observing joint state x (the physical game: x itself)."""
        return x

    def adversary_box(self, state: Tensor) -> tuple[Tensor, Tensor]:
        lo, hi = self.adversary_full_box()
        n = state.shape[0]
        return lo.expand(n, -1), hi.expand(n, -1)


def _broad(c: SceneConfig, r: ResetConfig) -> SceneConfig:
    from dataclasses import replace

    return replace(
        c, init_max_depth=r.broad_max_depth, init_shoulder=(0.0, math.pi), init_elbow=(-2.8, 2.8), init_clearance=0.0
    )


# --- the compiled game: the scene's queries as one CasADi Function -------------------------------
# The same equations as the torch scene (slide.scene, safefilters.arm, safefilters.geometry), in the
# same operation order, so the compiled game agrees with the torch one to rounding
# (tests/test_fast_step.py): at 128 envs the torch queries are hundreds of tiny ops per step.


def _dot(a: ca.SX, b: ca.SX) -> ca.SX:
    return a[0] * b[0] + a[1] * b[1]


def _project(x: ca.SX, origin: ca.SX, direction: ca.SX, length2: ca.SX) -> ca.SX:
    """`safefilters.geometry._project`: the parameter in [0, 1] of the closest point of a segment."""
    num = _dot(x - origin, direction)
    nonzero = length2 > POINT_LENGTH2
    return ca.fmin(ca.fmax(ca.if_else(nonzero, num / ca.if_else(nonzero, length2, 1.0), 0.0), 0.0), 1.0)


def segment_distance_sx(p0: ca.SX, p1: ca.SX, q0: ca.SX, q1: ca.SX) -> ca.SX:
    """`safefilters.geometry.segment_distance` of two 2-D segments (the distance only): the closest
    of the same five candidates, the first on ties (as torch's argmin)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e = _dot(d1, d1), _dot(d2, d2)
    n = d1[0] * d2[1] - d1[1] * d2[0]
    n2 = n * n
    crossing = n2 > PARALLEL_SIN2 * a * e
    m1 = d2[0] * r[1] - d2[1] * r[0]
    s_star = ca.fmin(ca.fmax(ca.if_else(crossing, (n * m1) / ca.if_else(crossing, n2, 1.0), 0.0), 0.0), 1.0)
    t_star = _project(p0 + s_star * d1, q0, d2, e)
    s_c: list[Any] = [s_star, 0.0, 1.0, _project(q0, p0, d1, a), _project(q1, p0, d1, a)]
    t_c: list[Any] = [t_star, _project(p0, q0, d2, e), _project(p1, q0, d2, e), 0.0, 1.0]
    # the first candidate's values, then the running best (CasADi expressions or the float candidates)
    best_s: Any = None
    best_t: Any = None
    best_sq: Any = None
    for s_k, t_k in zip(s_c, t_c):
        gap = p0 + s_k * d1 - q0 - t_k * d2
        sq = _dot(gap, gap)
        if best_sq is None:
            best_s, best_t, best_sq = s_k, t_k, sq
        else:
            better = sq < best_sq
            best_s, best_t = ca.if_else(better, s_k, best_s), ca.if_else(better, t_k, best_t)
            best_sq = ca.if_else(better, sq, best_sq)
    gap = p0 + best_s * d1 - q0 - best_t * d2
    return ca.sqrt(_dot(gap, gap))


def _arm_points(p: ArmParams, xa: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    ex, ey, px, py = kinematics(p, xa[0], xa[1], CASADI_OPS)
    base = cast(ca.SX, ca.DM(p.base))  # a constant: CasADi promotes it where it meets SX
    return base, ca.vertcat(ex, ey), ca.vertcat(px, py)


def _arm_observation(p: ArmParams, xa: ca.SX) -> ca.SX:
    """`TorchArm.observation`: cos/sin q, q̇, elbow, end effector, end-effector velocity."""
    _, elbow, ee = _arm_points(p, xa)
    (l1, l2), th = p.link_lengths, p.base_angle
    q1, q2, qd1, qd2 = xa[0], xa[1], xa[2], xa[3]
    t1, t12 = q1 + th, q1 + q2 + th
    ve = ca.vertcat(-l1 * ca.sin(t1) * qd1, l1 * ca.cos(t1) * qd1)
    w12 = qd1 + qd2
    vp = ve + ca.vertcat(-l2 * ca.sin(t12) * w12, l2 * ca.cos(t12) * w12)
    return ca.vertcat(ca.cos(q1), ca.sin(q1), ca.cos(q2), ca.sin(q2), qd1, qd2, elbow, ee, vp)


def scene_queries_sx(c: SceneConfig, x: ca.SX) -> ca.SX:
    """[observation (24); -min capsule distance; target margin; robot ee (2); human ee (2)] of x (8)."""
    xr, xh = x[:4], x[4:]
    br, er, pr = _arm_points(c.robot, xr)
    bh, eh, ph = _arm_points(c.human, xh)
    dists = [
        segment_distance_sx(a0, a1, b0, b1) - c.robot.link_radius - c.human.link_radius
        for a0, a1 in ((br, er), (er, pr))
        for b0, b1 in ((bh, eh), (eh, ph))
    ]
    d_min = dists[0]
    for d in dists[1:]:
        d_min = ca.fmin(d_min, d)
    objects = [ca.sqrt(_dot(pr - ca.DM(o), pr - ca.DM(o))) for o in c.objects]
    l_min = objects[0]
    for d in objects[1:]:
        l_min = ca.fmin(l_min, d)
    return ca.vertcat(
        _arm_observation(c.robot, xr), _arm_observation(c.human, xh), -d_min, l_min - c.target_radius, pr, ph
    )


@functools.cache
def _compiled_functions(c: SceneConfig) -> tuple[ca.Function, ca.Function]:
    """(x, u_R, u_H) -> [x⁺; queries(x⁺)] and x -> queries(x), compiled to C (once per process)."""
    step, _ = _step_function(c, False)
    x, u_r, u_h = ca.SX.sym("x", 8), ca.SX.sym("u_robot", 2), ca.SX.sym("u_human", 2)
    x_next = step(x, u_r, u_h)
    step_fn, _ = build_function("game_step", [x, u_r, u_h], [ca.vertcat(x_next, scene_queries_sx(c, x_next))], True)
    query_fn, _ = build_function("game_queries", [x], [scene_queries_sx(c, x)], True)
    return step_fn, query_fn
