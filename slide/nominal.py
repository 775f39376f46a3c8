"""The nominal robot controller (NoSafety): computed-torque control to the closest object.

`NominalController` evaluates the law through the mapped CasADi Function (the deployed baseline).
The robot's future end-effector plan that the conditional predictor is conditioned on rolls the
same law out: `NominalPlan` as one CasADi Function of the whole 2 s rollout, mapped over the batch
(the belief games use it: about 7x faster than torch per op, 45x when compiled to C), and
`nominal_plan` in torch (the reference, and for figures). Both use `computed_torque_law`, the one
definition, and the arm's one RK4 integrator.
"""
from __future__ import annotations

import functools
import warnings
from typing import Callable

import casadi as ca
import numpy as np
import torch

from safefilters.arm import ArmParams, CasadiArm
from safefilters.computed_torque import CasadiComputedTorque, PDGains, torch_computed_torque

from .scene import Scene, check_state

Tensor = torch.Tensor


def closest_object(scene: Scene, x: Tensor) -> Tensor:
    """Index (B,) of the object nearest the robot's end effector."""
    _, _, ee = scene.robot.points(x[:, :4])
    return scene.object_distances(ee).argmin(dim=1)


class NominalController:
    """NoSafety: CasADi computed-torque control of the robot toward the closest object."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.law = CasadiComputedTorque(scene.config.robot, scene.config.robot_gains)

    def __call__(self, state: np.ndarray) -> np.ndarray:
        x = check_state(state)
        target = self.scene.objects[closest_object(self.scene, x)]
        return self.law(x[:, :4].numpy(), target.numpy())


PlanStep = Callable[[Tensor, Tensor], Tensor]  # (robot joint state (B, 4), target (B, 2)) -> next state


def nominal_step(scene: Scene, substeps: int | None = None) -> PlanStep:
    """One control period of the robot under the nominal law, the human ignored."""
    c = scene.config
    substeps = substeps or c.substeps

    def step(xr: Tensor, target: Tensor) -> Tensor:
        u = torch_computed_torque(c.robot, c.robot_gains, xr, target)
        return scene.robot.step(xr, u, c.dt, substeps)

    return step


def nominal_plan(scene: Scene, x: Tensor, steps: int, goal: Tensor | None = None,
                 substeps: int | None = None, step: PlanStep | None = None) -> Tensor:
    """Robot end-effector positions (B, steps, 2) over the next `steps` control periods when it
    follows the nominal law toward `goal` (default: the closest object now), the human ignored.

    `substeps` (default: the scene's) trades integration accuracy for speed in training loops;
    `step` (from `nominal_step`) replaces the period. `NominalPlan` gives the same numbers faster."""
    step = step or nominal_step(scene, substeps)
    xr = x[:, :4]
    if goal is None:
        goal = closest_object(scene, x)
    target = scene.objects[goal]
    out = []
    for _ in range(steps):
        xr = step(xr, target)
        out.append(scene.robot.points(xr)[2])
    return torch.stack(out, dim=1)


JIT_OPTIONS = {"flags": ["-O2"], "verbose": False}  # CasADi's shell compiler (gcc by default)


@functools.lru_cache(maxsize=None)
def _plan_function(robot: ArmParams, gains: PDGains, dt: float, substeps: int, steps: int,
                   jit: bool) -> tuple[ca.Function, bool]:
    """(x (4), target (2)) -> end effector (2, steps) after each period under the nominal law, as
    one unrolled SX Function; with `jit`, compiled to C (about 10 s, once per process). Returns
    the Function and whether it was compiled."""
    arm = CasadiArm(robot)
    law = CasadiComputedTorque(robot, gains).function
    period = arm.rk4_step(dt, substeps)
    x, target = ca.SX.sym("x", 4), ca.SX.sym("target", 2)
    xk, ee = x, []
    for _ in range(steps):
        xk = period(xk, law(xk, target))
        ee.append(arm.end_effector(xk))
    out = ca.cse(ca.horzcat(*ee))
    if jit:
        try:
            opts = {"jit": True, "compiler": "shell", "jit_options": dict(JIT_OPTIONS)}
            return ca.Function("nominal_plan_c", [x, target], [out], opts), True
        except Exception as e:  # noqa: BLE001 (no C compiler, say: fall back, loudly)
            warnings.warn(f"compiling the nominal plan to C failed ({type(e).__name__}: {e}); running it in "
                          "CasADi's virtual machine (about 6x slower, same numbers)", RuntimeWarning, stacklevel=3)
    return ca.Function("nominal_plan", [x, target], [out]), False


class NominalPlan:
    """The nominal plan (as `nominal_plan`, to rounding) as one CasADi Function of the whole
    rollout, evaluated for the batch in one mapped call: per env about 300 us in CasADi's virtual
    machine and 50 us compiled to C (`jit`), against 2.5 ms in eager torch and 0.44 ms with
    torch.compile at 128 envs (`make bench`). Without a C compiler `jit` warns and runs uncompiled."""

    def __init__(self, scene: Scene, steps: int, substeps: int | None = None, jit: bool = False):
        c = scene.config
        self.scene, self.steps = scene, steps
        self.function, self.compiled = _plan_function(c.robot, c.robot_gains, c.dt, substeps or c.substeps,
                                                      steps, jit)
        self._mapped: dict[int, ca.Function] = {}

    def __call__(self, x: Tensor, goal: Tensor | None = None) -> Tensor:
        """Robot end-effector positions (B, steps, 2) toward `goal` (default: the closest object)."""
        if goal is None:
            goal = closest_object(self.scene, x)
        n = x.shape[0]
        if n == 0:
            return torch.zeros(0, self.steps, 2, dtype=torch.float64)
        f = self._mapped.get(n)
        if f is None:
            f = self._mapped[n] = self.function.map(n, "serial")
        xr = x[:, :4].detach().to(torch.float64).numpy()
        target = self.scene.objects[goal].to(torch.float64).numpy()
        out = np.asarray(f(xr.T, target.T))  # (2, n * steps), item-major
        return torch.from_numpy(out.reshape(2, n, self.steps).transpose(1, 2, 0).copy())
