"""SLIDE with a fallback: SLIDE's policy while the person's torque stays inside SLIDE's inferred
bound, Robust-RA's policy when it leaves it, through `safefilters.hybrid.HybridSwitch`.

SLIDE's guarantee rests on the inference hypothesis: the person acts inside the CBP's predicted
control bound. The closed loop hands controllers only the joint states, so the person's applied
torque is *inferred* from consecutive states (`infer_human_torque`): the torque is held over the
control period (zero-order hold) and the human arm's motion does not depend on the robot's, so
u_H is the root of  human_step(x_H, u) − x_H' = 0  (velocity part), found by Newton's method on
the scene's own integrator, started from the continuous inverse dynamics
u ≈ M(q) q̈ + C(q, q̇) q̇ + b q̇ (`safefilters.arm.inverse_dynamics`) with q̈ from the velocity
difference. On the scene's smooth dynamics
(no speed limit) it recovers the applied torque to ~1e-6 N·m; rows whose residual stays large
(e.g. a saturated speed limit, where the torque is not observable) are reported as unobserved.

`BoundMonitorSignal` compares that torque u_H(t−1) with the bound SLIDE's game predicted at t−1
(the bound covers the torques at t−1 .. t+8, so the first one must lie in it): the excess is the
largest amount (N·m) by which a joint's torque lies outside. Control passes to Robust-RA as the
switch's `SwitchConfig` says and comes back after clean steps; Robust-RA's own game state is
tracked all along, so it acts on a current history when it takes over.
"""

from __future__ import annotations

import numpy as np
import torch

from safefilters.arm import inverse_dynamics
from safefilters.arm_torch import TORCH_OPS
from safefilters.hybrid import HybridSwitch, SwitchConfig

from .deploy import GameTracker, PolicyController, Tracking
from .scene import Scene

Tensor = torch.Tensor
RESIDUAL_TOL = 1e-4  # rad/s: a torque whose step misses the measured joint speeds by more is unobserved


@torch.no_grad()
def infer_human_torque(
    scene: Scene, x_prev: Tensor, x_next: Tensor, iters: int = 4, fd: float = 1e-5
) -> tuple[Tensor, Tensor]:
    """(u_H (B, 2) N·m, observed (B,) bool) applied between joint states x_prev and x_next (B, 8)."""
    c = scene.config
    xh, xh1 = x_prev[:, 4:].double(), x_next[:, 4:].double()
    a = (xh1[:, 2:] - xh[:, 2:]) / c.dt  # the continuous inverse dynamics at the period's midpoint
    mid = 0.5 * (xh[:, 2:] + xh1[:, 2:])
    t1, t2 = inverse_dynamics(c.human, 0.5 * (xh[:, 1] + xh1[:, 1]), mid[:, 0], mid[:, 1], a[:, 0], a[:, 1], TORCH_OPS)
    u = torch.stack([t1, t2], -1)

    def residual(v: Tensor) -> Tensor:
        return scene.human.step(xh, v, c.dt, c.substeps)[:, 2:] - xh1[:, 2:]

    eye = torch.eye(2, dtype=torch.float64)
    for _ in range(iters):
        r = residual(u)
        jac = torch.stack([(residual(u + fd * eye[j]) - r) / fd for j in range(2)], -1)  # (B, 2, 2)
        step = torch.linalg.solve(jac + 1e-12 * eye, r[..., None])[..., 0]
        u = torch.where(torch.isfinite(step), u - step, u)
    observed = torch.isfinite(u).all(1) & (residual(u).abs().amax(1) <= RESIDUAL_TOL)
    return u, observed


class BoundMonitorSignal:
    """The switch's signal: N·m by which the inferred human torque of the last control period lay
    outside the bound `tracker`'s game predicted one step earlier (0 inside; unobserved on the
    first step of an episode and where the torque cannot be inferred)."""

    def __init__(self, tracker: GameTracker):
        self.tracker = tracker
        self.scene: Scene = tracker.game.scene
        self.reset(0)

    def reset(self, batch: int) -> None:
        self._prev: tuple[Tensor, Tensor, Tensor] | None = None
        self.last_torque: Tensor | None = None  # the inferred u_H of the last call (diagnostics)

    def __call__(self, state) -> tuple[np.ndarray, np.ndarray]:
        self.tracker.require(state)
        x = torch.as_tensor(np.asarray(state), dtype=torch.float64)
        lo, hi = (t.double() for t in self.tracker.adversary_box())
        b = x.shape[0]
        if self._prev is None or self._prev[0].shape[0] != b:
            excess, observed = np.zeros(b), np.zeros(b, dtype=bool)
        else:
            x0, lo0, hi0 = self._prev
            u, ok = infer_human_torque(self.scene, x0, x)
            self.last_torque = u
            out = torch.maximum(lo0 - u, u - hi0).clamp_min(0.0).amax(1)
            excess, observed = out.numpy(), ok.numpy()
        self._prev = (x, lo.clone(), hi.clone())
        return excess, observed


def hybrid_controller(
    slide_solver, slide_game, robust_solver, robust_game, config: SwitchConfig = SwitchConfig()
) -> Tracking:
    """SLIDE's policy switching to Robust-RA's as `config` says; self-contained (both trackers are
    advanced once per call). `last_report` is the switch's (which policy acted, and why)."""
    if slide_game.scene.config != robust_game.scene.config:
        raise ValueError("the SLIDE and Robust-RA games are on different scenes")
    t_slide, t_robust = GameTracker(slide_game), GameTracker(robust_game)
    scene = slide_game.scene
    switch = HybridSwitch(
        PolicyController(slide_solver, t_slide),
        PolicyController(robust_solver, t_robust),
        BoundMonitorSignal(t_slide),
        scene.robot_low.double().numpy(),
        scene.robot_high.double().numpy(),
        config,
    )
    return Tracking(switch, t_slide, t_robust)


__all__ = ["infer_human_torque", "BoundMonitorSignal", "hybrid_controller"]
