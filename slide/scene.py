"""The shared two-arm tabletop scene: dynamics, margins l and g, observations, initial conditions.

A joint state batch is x = (q_R, q̇_R, q_H, q̇_H), shape (B, 8): robot columns 0-3, human 4-7.
Margins follow the paper and ISAACS: target l(x) <= 0 when the robot's end effector is within
`target_radius` of any object; failure g(x) > 0 when a robot and a human capsule overlap.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np
import torch

from safefilters.arm import CasadiArm
from safefilters.arm_torch import TorchArm
from safefilters.geometry import segment_distance

from .casadi_batch import BatchedFunction, build_function
from .config import SceneConfig

Tensor = torch.Tensor
STATE_DIM, OBS_DIM = 8, 24


def check_state(x, name: str = "state") -> Tensor:
    """Return x as a (B, 8) float64 tensor, or raise a ValueError naming the problem."""
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, Tensor) else x)
    if t.ndim != 2 or t.shape[1] != STATE_DIM:
        raise ValueError(f"{name} must have shape (B, {STATE_DIM}) = (q_R, q̇_R, q_H, q̇_H), got {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        rows = (~torch.isfinite(t).all(dim=1)).nonzero().flatten()[:5].tolist()
        raise ValueError(f"{name} contains NaN or inf (rows {rows})")
    return t.to(torch.float64)


class Scene:
    """Batched torch evaluation of the tabletop scene."""

    def __init__(self, config: SceneConfig = SceneConfig()):
        self.config = config
        self.robot = TorchArm(config.robot)
        self.human = TorchArm(config.human)
        self.objects = torch.tensor(config.objects, dtype=torch.float64)  # (G, 2)
        self.object_classes = torch.tensor(config.object_classes)  # (G,)
        self.robot_low = torch.as_tensor(config.robot.torque_low)
        self.robot_high = torch.as_tensor(config.robot.torque_high)
        self.human_low = torch.as_tensor(config.human.torque_low)
        self.human_high = torch.as_tensor(config.human.torque_high)
        # arms with the same links share one batched integration (base and torque box do not
        # enter the rigid-body dynamics; each half keeps its own drives: speed limit and viscous
        # friction, passed per row), halving the op count
        self._same_inertia = (config.robot.link_lengths, config.robot.link_masses) == (
            config.human.link_lengths,
            config.human.link_masses,
        )
        inf = torch.full((2,), torch.inf, dtype=torch.float64)
        self._fused_limits = (
            None
            if self.robot.speed_limit is None and self.human.speed_limit is None
            else tuple(a.speed_limit if a.speed_limit is not None else inf for a in (self.robot, self.human))
        )
        b_r, b_h = config.robot.joint_friction, config.human.joint_friction
        self._fused_friction = (
            None if b_r == b_h else (torch.tensor(b_r, dtype=torch.float64), torch.tensor(b_h, dtype=torch.float64))
        )

    # --- dynamics ---
    def step(self, x: Tensor, u_robot: Tensor, u_human: Tensor) -> Tensor:
        """One control period with both torques held, each clipped to its arm's box."""
        c = self.config
        u_r = torch.maximum(torch.minimum(u_robot.to(x.dtype), self.robot_high), self.robot_low)
        u_h = torch.maximum(torch.minimum(u_human.to(x.dtype), self.human_high), self.human_low)
        if self._same_inertia:
            n = x.shape[0]
            both = self.robot.step(
                torch.cat([x[:, :4], x[:, 4:]]),
                torch.cat([u_r, u_h]),
                c.dt,
                c.substeps,
                self._limits_for(n),
                self._friction_for(n),
            )
            return torch.cat([both[:n], both[n:]], dim=-1)
        xr = self.robot.step(x[:, :4], u_r, c.dt, c.substeps)
        xh = self.human.step(x[:, 4:], u_h, c.dt, c.substeps)
        return torch.cat([xr, xh], dim=-1)

    def _limits_for(self, n: int) -> Tensor | None:
        """Per-row joint speed limits (2n, 2) for the fused step: robot rows, then human rows."""
        if self._fused_limits is None:
            return None
        r, h = self._fused_limits
        return torch.cat([r.expand(n, 2), h.expand(n, 2)])

    def _friction_for(self, n: int) -> Tensor | None:
        """Per-row viscous friction (2n, 2) for the fused step, or None where both arms' agree."""
        if self._fused_friction is None:
            return None
        r, h = self._fused_friction
        return torch.cat([r.expand(n, 2), h.expand(n, 2)])

    # --- geometry ---
    def links(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Link segments (B, 2 links, 2 endpoints, 2) of the robot and of the human."""
        out = []
        for arm, xa in ((self.robot, x[:, :4]), (self.human, x[:, 4:])):
            base, elbow, ee = arm.points(xa)
            out.append(torch.stack([torch.stack([base, elbow], 1), torch.stack([elbow, ee], 1)], 1))
        return out[0], out[1]

    def link_pair_distances(self, x: Tensor):
        """Segment distances for the 4 robot-link/human-link pairs, batched as (B, 2, 2)."""
        r, h = self.links(x)
        rp = r[:, :, None].expand(-1, 2, 2, 2, 2)  # (B, i_robot, j_human, end, xy)
        hp = h[:, None, :].expand(-1, 2, 2, 2, 2)
        return segment_distance(rp[..., 0, :], rp[..., 1, :], hp[..., 0, :], hp[..., 1, :])

    def min_capsule_distance(self, x: Tensor) -> Tensor:
        c = self.config
        d = self.link_pair_distances(x).distance - c.robot.link_radius - c.human.link_radius
        return d.flatten(1).min(dim=1).values

    # --- margins ---
    def failure_margin(self, x: Tensor) -> Tensor:
        """g(x) = −(smallest capsule distance); failure (collision) when g > 0."""
        return -self.min_capsule_distance(x)

    def object_distances(self, ee: Tensor) -> Tensor:
        """Distances (B, G) from end-effector positions (B, 2) to every object."""
        return (ee[:, None, :] - self.objects[None]).norm(dim=-1)

    def target_margin(self, x: Tensor) -> Tensor:
        """l(x) = distance from the robot's end effector to the nearest object − target radius."""
        _, _, ee = self.robot.points(x[:, :4])
        return self.object_distances(ee).min(dim=1).values - self.config.target_radius

    # --- observation ---
    def observe(self, x: Tensor) -> Tensor:
        """The paper's 24-D physical state: 12 numbers per arm (robot first)."""
        return torch.cat([self.robot.observation(x[:, :4]), self.human.observation(x[:, 4:])], dim=-1)

    def end_effectors(self, x: Tensor) -> tuple[Tensor, Tensor]:
        return self.robot.points(x[:, :4])[2], self.human.points(x[:, 4:])[2]

    def depth_into_table(self, x: Tensor) -> Tensor:
        """How far (B,) either arm's elbow or end effector reaches past its own base, along its facing."""
        depths = []
        for arm, xa in ((self.robot, x[:, :4]), (self.human, x[:, 4:])):
            p = arm.params
            facing = torch.tensor([-np.sin(p.base_angle), np.cos(p.base_angle)], dtype=x.dtype)
            _, elbow, ee = arm.points(xa)
            base = torch.tensor(p.base, dtype=x.dtype)
            depths += [((elbow - base) @ facing), ((ee - base) @ facing)]
        return torch.stack(depths, -1).max(dim=-1).values

    # --- initial conditions ---
    def sample_starts(self, n: int, generator: torch.Generator, oversample: int = 1) -> tuple[Tensor, Tensor]:
        """A trial's start: joint states (B, 8) and the human's initial goals (B,). The arms are drawn
        at rest (`sample_initial_states`), then the goals; with a head start
        (`SceneConfig.init_human_lead`) the human has already reached toward its goal for a while
        (`lead_human`). One definition for evaluation, data and training resets."""
        x = self.sample_initial_states(n, generator, oversample)
        goals = torch.randint(self.config.n_objects, (n,), generator=generator)
        return self.lead_human(x, goals, generator), goals

    def lead_human(self, x: Tensor, goals: Tensor, generator: torch.Generator) -> Tensor:
        """Give the human its head start: for a duration drawn from `init_human_lead` per row it
        follows its own reaching law toward `goals` (its chosen effort, no noise) while the robot
        holds still (zero torque). Rows whose arms end up closer than `init_clearance`, or with the
        robot already at an object, are drawn again (arms, then lead) from the same generator."""
        from safefilters.computed_torque import torch_computed_torque

        c = self.config
        lo, hi = c.init_human_lead
        if hi <= 0.0:
            return x
        h = c.human_model
        box = torch.as_tensor(c.human.torque_high, dtype=torch.float64)
        if h.effort_limit is not None:
            box = torch.minimum(box, torch.as_tensor(h.effort_limit, dtype=torch.float64))
        out, todo = x.clone(), torch.arange(x.shape[0])
        for _ in range(100):
            xs = out[todo]
            lead = lo + (hi - lo) * torch.rand(todo.numel(), generator=generator, dtype=torch.float64)
            k = torch.round(lead / c.dt).long()
            target = self.objects[goals[todo]]
            zero = torch.zeros(todo.numel(), 2, dtype=torch.float64)
            for step in range(int(k.max()) if k.numel() else 0):
                u_h = torch_computed_torque(c.human, h.gains, xs[:, 4:], target).clamp(-box, box)
                xs = torch.where((step < k)[:, None], self.step(xs, zero, u_h), xs)
            ok = (self.min_capsule_distance(xs) > c.init_clearance) & (self.target_margin(xs) > 0.05)
            out[todo[ok]] = xs[ok]
            todo = todo[~ok]
            if todo.numel() == 0:
                return out
            out[todo] = self.sample_initial_states(todo.numel(), generator)
        raise RuntimeError("could not give the human a collision-free head start; check init_human_lead")

    def sample_initial_states(self, n: int, generator: torch.Generator, oversample: int = 1) -> Tensor:
        """Random collision-free configurations of both arms at rest, robot not yet at an object.

        Rejection sampling; `oversample` candidates per wanted state and round (the first valid
        one is kept) trades a larger batch for fewer rounds. 1 is the evaluation's stream."""
        c = self.config
        out = torch.empty(n, STATE_DIM, dtype=torch.float64)
        todo = torch.arange(n)
        k = int(oversample)
        for _ in range(1000):
            m = todo.numel()
            u = torch.rand(m, k, 4, generator=generator, dtype=torch.float64).view(m * k, 4)
            sh, el = c.init_shoulder, c.init_elbow
            q = torch.stack(
                [
                    sh[0] + (sh[1] - sh[0]) * u[:, 0],
                    el[0] + (el[1] - el[0]) * u[:, 1],
                    sh[0] + (sh[1] - sh[0]) * u[:, 2],
                    el[0] + (el[1] - el[0]) * u[:, 3],
                ],
                -1,
            )
            x = torch.zeros(m * k, STATE_DIM, dtype=torch.float64)
            x[:, [0, 1, 4, 5]] = q
            ok = (
                (self.min_capsule_distance(x) > c.init_clearance)
                & (self.target_margin(x) > 0.05)
                & (self.depth_into_table(x) <= c.init_max_depth)
            ).view(m, k)
            found = ok.any(dim=1)
            first = ok.to(torch.int8).argmax(dim=1)  # the first valid candidate of each row
            x = x.view(m, k, STATE_DIM)[torch.arange(m), first]
            out[todo[found]] = x[found]
            todo = todo[~found]
            if todo.numel() == 0:
                return out
        raise RuntimeError("could not sample collision-free initial states; check init ranges in SceneConfig")


@functools.cache
def _step_function(config: SceneConfig, jit: bool) -> tuple[ca.Function, bool]:
    """(x (8), u_robot (2), u_human (2)) -> x⁺ (8): `Scene.step` as one SX Function (each arm with
    its own drives and the same RK4 as `TorchArm.step`); with `jit`, compiled to C."""
    x, u_r, u_h = ca.SX.sym("x", 8), ca.SX.sym("u_robot", 2), ca.SX.sym("u_human", 2)
    out = []
    for params, xa, u in ((config.robot, x[:4], u_r), (config.human, x[4:], u_h)):
        lo, hi = ca.DM(params.torque_low), ca.DM(params.torque_high)
        out.append(CasadiArm(params).rk4_step(config.dt, config.substeps)(xa, ca.fmin(ca.fmax(u, lo), hi)))
    return build_function("scene_step", [x, u_r, u_h], [ca.vertcat(*out)], jit)


class CompiledSceneStep:
    """`Scene.step` (to rounding) as one mapped CasADi Function, compiled to C with `jit` (a second
    or two, once per process; warns and runs uncompiled without a C compiler). Training loops use
    it: at 128 envs it replaces 32 derivative evaluations of small-tensor torch ops (`slide bench`)."""

    def __init__(self, config: SceneConfig, jit: bool = True):
        function, self.compiled = _step_function(config, jit)
        self._batched = BatchedFunction(function)

    def __call__(self, x: Tensor, u_robot: Tensor, u_human: Tensor) -> Tensor:
        return self._batched(x, u_robot, u_human)[:, :, 0]
