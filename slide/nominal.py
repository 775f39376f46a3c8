"""The nominal robot controller (NoSafety): computed-torque control to the closest object.

`NominalController` evaluates the law through the mapped CasADi Function (the deployed baseline).
The robot's future end-effector plan that the conditional predictor is conditioned on rolls the
same law out: `NominalPlan` as one CasADi Function of the whole 2 s rollout, mapped over the batch
(the belief games use it: about 6x faster than the torch rollout at 128 envs, 20x compiled to C), and
`nominal_plan` in torch (the reference, and for figures). Both use `computed_torque_law`, the one
definition, and the arm's one RK4 integrator.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np
import torch

from safefilters.arm import ArmParams, CasadiArm
from safefilters.computed_torque import CasadiComputedTorque, PDGains, torch_computed_torque

from .casadi_batch import BatchedFunction, build_function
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


def nominal_plan(
    scene: Scene, x: Tensor, steps: int, goal: Tensor | None = None, substeps: int | None = None
) -> Tensor:
    """Robot end-effector positions (B, steps, 2) over the next `steps` control periods when it
    follows the nominal law toward `goal` (default: the closest object now), the human ignored.

    `substeps` (default: the scene's) trades integration accuracy for speed in training loops.
    `NominalPlan` gives the same numbers faster."""
    c = scene.config
    substeps = substeps or c.substeps
    xr = x[:, :4]
    if goal is None:
        goal = closest_object(scene, x)
    target = scene.objects[goal]
    out = []
    for _ in range(steps):
        xr = scene.robot.step(xr, torch_computed_torque(c.robot, c.robot_gains, xr, target), c.dt, substeps)
        out.append(scene.robot.points(xr)[2])
    return torch.stack(out, dim=1)


@functools.cache
def _plan_function(
    robot: ArmParams, gains: PDGains, dt: float, substeps: int, steps: int, jit: bool
) -> tuple[ca.Function, bool]:
    """(x (4), target (2)) -> end effector (2, steps) after each period under the nominal law, as
    one unrolled SX Function; with `jit`, compiled to C (about 10 s, once per process)."""
    arm = CasadiArm(robot)
    law = CasadiComputedTorque(robot, gains).function
    period = arm.rk4_step(dt, substeps)
    x, target = ca.SX.sym("x", 4), ca.SX.sym("target", 2)
    xk, ee = x, []
    for _ in range(steps):
        xk = period(xk, law(xk, target))
        ee.append(arm.end_effector(xk))
    return build_function("nominal_plan", [x, target], [ca.horzcat(*ee)], jit)


# "auto" compiles the plan at the first batch of at least this many rows (a closed loop of many
# trials); smaller batches run in the virtual machine, whose numbers are the compiled ones bitwise
AUTO_JIT_ROWS = 256


class NominalPlan:
    """The nominal plan (as `nominal_plan`, to rounding) as one CasADi Function of the whole
    rollout, evaluated for the batch in one mapped call: per env about 240 us in CasADi's virtual
    machine and 60 us compiled to C (`jit`; compiling takes about 10 s, once per machine: the compiled
    functions are cached, `slide.casadi_batch`), against 1.4 ms for the torch rollout at 128 envs
    (`slide bench`). `jit="auto"` compiles at the first batch of AUTO_JIT_ROWS or more rows and runs
    smaller ones uncompiled (the same numbers). Without a C compiler `jit` warns and runs uncompiled."""

    def __init__(self, scene: Scene, steps: int, substeps: int | None = None, jit: bool | str = False):
        if jit not in (True, False, "auto"):
            raise ValueError(f"jit must be True, False or 'auto', got {jit!r}")
        c = scene.config
        self.scene, self.steps, self._auto = scene, steps, jit == "auto"
        self._key = (c.robot, c.robot_gains, c.dt, substeps or c.substeps, steps)
        function, self.compiled = _plan_function(*self._key, jit is True)
        self._batched = BatchedFunction(function)

    def __call__(self, x: Tensor, goal: Tensor | None = None) -> Tensor:
        """Robot end-effector positions (B, steps, 2) toward `goal` (default: the closest object)."""
        if goal is None:
            goal = closest_object(self.scene, x)
        if self._auto and x.shape[0] >= AUTO_JIT_ROWS:
            self._auto = False  # one try: compiled from now on, or uncompiled (warned) without a compiler
            function, self.compiled = _plan_function(*self._key, True)
            self._batched = BatchedFunction(function)
        return self._batched(x[:, :4], self.scene.objects[goal]).transpose(1, 2)
