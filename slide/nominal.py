"""The nominal robot controller (NoSafety): computed-torque control to the closest object.

`NominalController` evaluates the law through the mapped CasADi Function (the deployed baseline);
`nominal_plan` rolls the same law out in torch to give the robot's future end-effector plan that
the conditional predictor is conditioned on. Both use `computed_torque_law`, the one definition.
"""
from __future__ import annotations

import warnings
from typing import Callable

import numpy as np
import torch

from safefilters.computed_torque import CasadiComputedTorque, torch_computed_torque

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


class CompiledStep:
    """A `PlanStep` through torch.compile: the law and its RK4 substeps fused into one kernel
    (0.5 ms against 3.8 ms eager at 128 envs, measured; about a minute to compile once per
    process). If compilation fails (no C++ compiler, say) it warns once and runs eagerly."""

    def __init__(self, step: PlanStep, compiler: Callable | None = None):
        compiler = compiler or (lambda f: torch.compile(f, dynamic=True))
        self.eager, self.compiled = step, compiler(step)

    def __call__(self, xr: Tensor, target: Tensor) -> Tensor:
        if self.compiled is not None:
            try:
                return self.compiled(xr, target)
            except Exception as e:  # noqa: BLE001 (any backend failure: fall back, loudly)
                warnings.warn(f"torch.compile of the nominal plan failed ({type(e).__name__}: {e}); "
                              "running it eagerly (slower, same result)", RuntimeWarning, stacklevel=2)
                self.compiled = None
        return self.eager(xr, target)


def nominal_plan(scene: Scene, x: Tensor, steps: int, goal: Tensor | None = None,
                 substeps: int | None = None, step: PlanStep | None = None) -> Tensor:
    """Robot end-effector positions (B, steps, 2) over the next `steps` control periods when it
    follows the nominal law toward `goal` (default: the closest object now), the human ignored.

    `substeps` (default: the scene's) trades integration accuracy for speed in training loops;
    `step` (from `nominal_step`, possibly compiled) replaces the eager period."""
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
