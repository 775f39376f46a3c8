"""The solver's gradient step, computed as the reference update (reference.py) computes it, faster.

Same losses, gradients and random draws (in the same order) as `reference.reference_update`, to
float rounding (tests/test_fast_update.py); what is different is how:

* the twin critic is one `StackedTwinCritic`: both twins in one batched matmul per layer, for the
  critic loss, the target and the actor losses, with in-place activations;
* the actor losses read the critic's weights detached instead of toggling ``requires_grad`` on
  every critic tensor around them (no gradient reaches the critic either way);
* the critic loss is one reduction over the stacked ``(2, batch)`` values;
* the optimisers run `torch.optim.Adam` with the solver's `adam_options` (the fused kernel),
  on half as many critic tensors, and the Polyak average lerps half as many.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from ..training_checks import finite_scalar
from .config import gamma_at

__all__ = ["fast_update", "critic_loss", "adam_step", "temperature_grad"]

# the one-group Adam options `adam_step` runs itself (anything else goes through Optimizer.step)
_LEAN_ADAM = {
    "fused": True,
    "amsgrad": False,
    "maximize": False,
    "capturable": False,
    "differentiable": False,
    "decoupled_weight_decay": False,
}


def critic_loss(q: Tensor, y: Tensor) -> Tensor:
    """Sum over the twins of each twin's mean squared error to the targets: ``q`` (2, n), ``y`` (n,)."""
    return (q - y).square().mean(1).sum()


def adam_step(opt: torch.optim.Adam) -> None:
    """``opt.step()`` of a fused one-group Adam whose state exists, without the Optimizer wrapper's
    per-call work (profiler records, grad-mode switch, state regrouping): the same two kernels
    (`_foreach_add_` on the step counts, `_fused_adam_`) on the same tensors, so the same floats.
    Any other optimiser, option, hook, missing gradient or first step goes through ``opt.step()``."""
    group = opt.param_groups[0]
    params = group["params"]
    state = opt.state
    lean = (
        len(opt.param_groups) == 1
        and all(group.get(k) == v for k, v in _LEAN_ADAM.items())
        and not group["weight_decay"]
        and not isinstance(group["lr"], Tensor)
        and not (opt._optimizer_step_pre_hooks or opt._optimizer_step_post_hooks or _global_step_hooks())
        and all(p.grad is not None and p in state for p in params)
    )
    if not lean:
        opt.step()
        return
    steps = [state[p]["step"] for p in params]
    beta1, beta2 = group["betas"]
    with torch.no_grad():
        torch._foreach_add_(steps, 1)
        torch._fused_adam_(
            params,
            [p.grad for p in params],
            [state[p]["exp_avg"] for p in params],
            [state[p]["exp_avg_sq"] for p in params],
            [],
            steps,
            amsgrad=False,
            lr=group["lr"],
            beta1=beta1,
            beta2=beta2,
            weight_decay=0.0,
            eps=group["eps"],
            maximize=False,
            grad_scale=None,
            found_inf=None,
        )


def _global_step_hooks() -> bool:
    """Whether any optimizer step hook is registered for every optimiser (torch.optim.optimizer)."""
    from torch.optim import optimizer

    return bool(optimizer._global_optimizer_pre_hooks or optimizer._global_optimizer_post_hooks)


def temperature_grad(x: Tensor) -> Tensor:
    """The gradient in ``log α`` (a 0-d tensor) of the temperature loss ``-(log α * x).mean()``
    (``x`` = log π + target entropy, 1-D), formed with autograd's own operations in its order (the
    negated seed spread by the mean's backward, times ``x``, summed back to a scalar), so it is
    autograd's gradient to the bit without building and running a graph."""
    seed = torch.ones((), dtype=x.dtype, device=x.device).neg()
    return (seed.expand(x.shape) / x.numel() * x).sum(0, keepdim=True).view(())


def _critic_input(obs: Tensor, a_r: Tensor, a_a: Tensor) -> Tensor:
    return torch.cat([obs, a_r, a_a], dim=-1)


def fast_update(s: Any, phase: str) -> None:
    """One gradient step of solver ``s`` (a `StackedTwinCritic` critic): critic always; the phase's
    actor (and temperature) every actor_every."""
    c = s.cfg
    idx = s.buffer.sample_index(c.batch_size, s.rng)
    b = s.buffer.take(idx)
    gamma = gamma_at(c, s.grad_steps)
    with torch.no_grad():
        chains = s._chains(idx, b["mean_row"]) if c.mean_rows_n_step > 1 else None
        nxt = b  # where the target bootstraps: the next state, or the end of each row's chain
        if chains is not None:
            rows, length = chains
            last = rows.gather(1, (length - 1)[:, None]).squeeze(1)
            nxt = s.buffer.take(last, ("next_obs", "next_low", "next_high"))
        if c.deterministic_robot_target:
            a_r2 = s.robot.deterministic(nxt["next_obs"])
        else:
            a_r2 = s.robot.act(nxt["next_obs"], s.rng)
        if phase == "robot":  # the behaviour adversary of phase 1 is uniform in its box
            a_a2_unit = s._uniform(c.batch_size, s.adv_dim)
        else:
            a_a2_unit = s.adversary.act(nxt["next_obs"], s.rng)
        _, a_a2 = s._adv_to_full(a_a2_unit, nxt["next_low"], nxt["next_high"])
        qt = s.critic_target.twins(_critic_input(nxt["next_obs"], a_r2, a_a2))
        q_next = 0.5 * (qt[0] + qt[1]) + 0.5 * c.target_twin_weight * (qt[0] - qt[1]).abs()
        if chains is None:
            y = s._backup(b["l"], b["g"], q_next, b["terminal"], gamma)
        else:
            y = s._chain_backup(*chains, q_next, gamma)
    q = s.critic.twins(_critic_input(b["obs"], b["a_r"], b["a_a"]))
    loss_c = critic_loss(q, y)
    step = f"gradient step {s.grad_steps}"
    value_c = finite_scalar(loss_c, "critic loss", step)  # the log's read-back, checked before the step
    s._step_opt("critic", loss_c, s._params["critic"])
    ch = s._chunk
    ch["critic_loss"] += value_c
    ch["q_mean"] += float(q[0].detach().mean())
    ch["n_critic"] += 1

    if s.grad_steps % c.actor_every == 0:
        target_h = c.target_entropy_per_dim
        if phase in ("robot", "alt_robot"):
            a_r, logp = s.robot.sample(b["obs"], s.rng)
            qa = s.critic.twins(_critic_input(b["obs"], a_r, b["a_a"]), detached=True)
            loss = (torch.maximum(qa[0], qa[1]) + s._alpha("robot") * logp).mean()
            value = finite_scalar(loss, "robot actor loss", step)
            s._step_opt("robot", loss, s._params["robot"])
            s._update_alpha("robot", logp.detach(), target_h * s.robot_dim)
            ch["robot_loss"] += value
            ch["n_robot"] += 1
        else:
            a_unit, logp = s.adversary.sample(b["obs"], s.rng)
            _, a_a = s._adv_to_full(a_unit, b["low"], b["high"])
            qa = s.critic.twins(_critic_input(b["obs"], b["a_r"], a_a), detached=True)
            loss = (-torch.minimum(qa[0], qa[1]) + s._alpha("adversary") * logp).mean()
            value = finite_scalar(loss, "adversary actor loss", step)
            s._step_opt("adversary", loss, s._params["adversary"])
            s._update_alpha("adversary", logp.detach(), target_h * s.adv_dim)
            ch["adversary_loss"] += value
            ch["n_adversary"] += 1

    with torch.no_grad():
        torch._foreach_lerp_(s._params["critic_target"], s._params["critic"], c.tau)
    s.grad_steps += 1
