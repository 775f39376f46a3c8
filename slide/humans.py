"""Simulated humans (paper Sec. V), batched over trials.

Each human drives its arm to its current goal object with its own computed-torque law plus noise
and keeps a Bayesian belief over the robot's goal, b_H(g) ∝ P(u_R | q_R, g) b_H(g). The likelihood
(`HumanConfig.inference`) either reads what the robot's action does, Boltzmann-rational in the
speed at which its end effector then closes on g ("motion": any controller is read as a person
would read it), or compares the robot's torque with the nominal torque that heads to g ("torque":
the earlier model, which reads NoSafety only). The kinds differ only in how they pick their goal
from that belief:

- influenceable: if the robot's likeliest goal has p > 0.3 and the class of the human's goal,
  switch to the robot's least likely goal (the paper's rule);
- stubborn (OOD): never switches;
- adversarial (OOD): always takes the goal it believes the robot is heading to.
"""

from __future__ import annotations

import torch

from safefilters.computed_torque import torch_computed_torque

from .scene import Scene

Tensor = torch.Tensor
HUMAN_KINDS = ("influenceable", "stubborn", "adversarial")


def check_human_kind(kind: str) -> str:
    if kind not in HUMAN_KINDS:
        raise ValueError(f"unknown human {kind!r}; choose one of {', '.join(HUMAN_KINDS)}")
    return kind


class SimulatedHuman:
    """A batch of simulated humans of one kind. Call `act`, step the scene, then `observe`."""

    def __init__(self, scene: Scene, kind: str, goals: Tensor, generator: torch.Generator):
        self.scene, self.kind = scene, check_human_kind(kind)
        self.cfg = scene.config.human_model
        self.generator = generator
        n, g = goals.shape[0], scene.config.n_objects
        self.goal = goals.clone().long()
        self.belief = torch.full((n, g), 1.0 / g, dtype=torch.float64)
        self.switches = torch.zeros(n, dtype=torch.long)
        # the torques it uses: its arm's box, narrowed to the effort it chooses (if it has a limit)
        self.u_low, self.u_high = scene.human_low, scene.human_high
        if self.cfg.effort_limit is not None:
            effort = torch.as_tensor(self.cfg.effort_limit, dtype=self.u_high.dtype)
            self.u_low, self.u_high = torch.maximum(self.u_low, -effort), torch.minimum(self.u_high, effort)
        if self.kind == "adversarial":
            self.choose_goal(torch.ones(n, dtype=torch.bool))

    def act(self, x: Tensor) -> Tensor:
        """Human torques (B, 2): computed torque toward the current goal plus Gaussian noise."""
        xh = x[:, 4:]
        target = self.scene.objects[self.goal]
        u = torch_computed_torque(self.scene.config.human, self.cfg.gains, xh, target)
        noise = torch.randn(u.shape, generator=self.generator, dtype=u.dtype) * self.cfg.torque_noise_std
        return torch.maximum(torch.minimum(u + noise, self.u_high), self.u_low)

    def goal_likelihoods(self, x: Tensor, u_robot: Tensor, x_next: Tensor | None = None) -> Tensor:
        """Log P(u_R | q_R, g) for every object g, (B, G), up to a constant. The "motion" reading
        needs the state after the action, `x_next`."""
        if self.cfg.inference == "motion":
            if x_next is None:
                raise ValueError("the motion reading of the robot's goal needs the state after its action (x_next)")
            return self.cfg.belief_beta * self.progress_rates(x_next)
        c, scene = self.scene.config, self.scene
        n, g = x.shape[0], c.n_objects
        xr = x[:, :4].repeat_interleave(g, 0)
        goals = torch.arange(g).repeat(n)
        u_g = torch_computed_torque(c.robot, c.robot_gains, xr, scene.objects[goals]).view(n, g, 2)
        err = ((u_robot.to(u_g.dtype)[:, None, :] - u_g) ** 2).sum(-1)
        return -err / (2 * self.cfg.belief_sigma**2)

    def progress_rates(self, x: Tensor) -> Tensor:
        """(B, G) m/s: the speed at which the robot's end effector closes on each object at state x
        (its velocity projected on the direction to the object)."""
        _, _, ee = self.scene.robot.points(x[:, :4])
        _, v = self.scene.robot.point_velocities(x[:, :4])
        to_goal = self.scene.objects.to(ee.dtype)[None] - ee[:, None]  # (B, G, 2)
        return (to_goal * v[:, None]).sum(-1) / to_goal.norm(dim=-1).clamp_min(1e-9)

    def observe(self, x: Tensor, u_robot: Tensor, active: Tensor | None = None, x_next: Tensor | None = None) -> Tensor:
        """Bayes-update the belief with the robot's action at state x (and, for the motion reading,
        the state x_next it led to), then apply the switch rule.

        Returns a (B,) bool mask of humans that changed goal. `active` masks finished trials out.
        """
        logb = torch.log(self.belief) + self.goal_likelihoods(x, u_robot, x_next)
        b = torch.softmax(logb, dim=1)
        b = (1 - self.cfg.belief_floor) * b + self.cfg.belief_floor / b.shape[1]
        if active is not None:
            b = torch.where(active[:, None], b, self.belief)
        self.belief = b
        mask = torch.ones_like(self.goal, dtype=torch.bool) if active is None else active
        return self.choose_goal(mask)

    def choose_goal(self, mask: Tensor) -> Tensor:
        """Apply this kind's goal rule to the current belief where `mask`; return who changed goal."""
        old = self.goal.clone()
        likeliest = self.belief.argmax(dim=1)
        if self.kind == "influenceable":
            classes = self.scene.object_classes
            confident = self.belief.max(dim=1).values > self.cfg.switch_threshold
            same_class = classes[likeliest] == classes[self.goal]
            switch = confident & same_class & mask
            self.goal = torch.where(switch, self.belief.argmin(dim=1), self.goal)
        elif self.kind == "adversarial":
            self.goal = torch.where(mask, likeliest, self.goal)
        changed = self.goal != old
        self.switches += changed.long()
        return changed
