"""The nominal robot controller (NoSafety): computed-torque control to the closest object.

`NominalController` evaluates the law through the mapped CasADi Function (the deployed baseline);
`nominal_plan` rolls the same law out in torch to give the robot's future end-effector plan that
the conditional predictor is conditioned on. Both use `computed_torque_law`, the one definition.
"""
from __future__ import annotations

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


def nominal_plan(scene: Scene, x: Tensor, steps: int, goal: Tensor | None = None,
                 substeps: int | None = None) -> Tensor:
    """Robot end-effector positions (B, steps, 2) over the next `steps` control periods when it
    follows the nominal law toward `goal` (default: the closest object now), the human ignored.

    `substeps` (default: the scene's) trades integration accuracy for speed in training loops."""
    c = scene.config
    substeps = substeps or c.substeps
    xr = x[:, :4]
    if goal is None:
        goal = closest_object(scene, x)
    target = scene.objects[goal]
    out = []
    for _ in range(steps):
        u = torch_computed_torque(c.robot, c.robot_gains, xr, target)
        xr = scene.robot.step(xr, u, c.dt, substeps)
        out.append(scene.robot.points(xr)[2])
    return torch.stack(out, dim=1)
