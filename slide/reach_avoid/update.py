"""The solver's gradient step, computed as the reference update (reference.py) computes it, faster.

Same losses, gradients and random draws (in the same order) as `reference.reference_update`, to
float rounding (tests/test_fast_update.py); what is different is how:

* the twin critic is one `StackedTwinCritic`: both twins in one batched matmul per layer, for the
  critic loss, the target and the actor losses, with in-place activations;
* the actor losses read the critic's weights detached instead of toggling ``requires_grad`` on
  every critic tensor around them (no gradient reaches the critic either way);
* the critic loss is one reduction over the stacked ``(2, batch)`` values;
* the optimisers run `torch.optim.Adam` with the state's `adam_options` (the fused kernel),
  on half as many critic tensors, and the Polyak average lerps half as many.
"""

from __future__ import annotations

from typing import cast

import torch
from torch import Tensor, nn

from ..training_checks import finite_scalar
from . import targets
from .collection import adv_to_full, uniform
from .config import SolverConfig, gamma_at
from .stacked import StackedTwinCritic
from .state import TrainState, optimisers

__all__ = ["fast_update", "critic_loss", "adam_step", "temperature_grad", "step_optimiser", "update_alpha"]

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


def step_optimiser(state: TrainState, cfg: SolverConfig, name: str, loss: Tensor, params: list) -> None:
    """Backpropagate ``loss`` into ``params`` (their gradients reset first, as the optimiser's
    zero_grad(set_to_none=True)), then `apply_grads`."""
    for p in params:
        p.grad = None
    loss.backward()
    apply_grads(state, cfg, name, params)


def apply_grads(state: TrainState, cfg: SolverConfig, name: str, params: list) -> None:
    """Clip (SolverConfig.grad_clip) and take optimiser ``name``'s step on the gradients in ``params``."""
    if cfg.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
    adam_step(optimisers(state, cfg)[name])


def update_alpha(state: TrainState, cfg: SolverConfig, who: str, logp: Tensor, target_entropy: float) -> None:
    """One step of ``who``'s temperature toward the target entropy (when SolverConfig.learn_alpha)."""
    if not cfg.learn_alpha:
        return
    # the loss -(log α (log π + H)).mean() is not logged: only its gradient is formed
    state.log_alpha[who].grad = temperature_grad(logp + target_entropy)
    apply_grads(state, cfg, f"alpha_{who}", [state.log_alpha[who]])


def _stacked(critic: nn.Module) -> StackedTwinCritic:
    """The state's critic (or target critic) as the stacked layout this update runs on."""
    return cast(StackedTwinCritic, critic)


def _critic_input(obs: Tensor, a_r: Tensor, a_a: Tensor) -> Tensor:
    return torch.cat([obs, a_r, a_a], dim=-1)


@torch.no_grad()
def _critic_targets(state: TrainState, cfg: SolverConfig, phase: str, idx: Tensor, b: dict[str, Tensor]) -> Tensor:
    """The backup targets of the sampled rows ``idx`` (``b``: their fields), bootstrapped on the
    target critic at the next state (or the end of each row's chain), next actions from the actors."""
    buffer, rng, sp = state.training_envs().buffer, state.training_envs().rng, state.spaces
    gamma = gamma_at(cfg, state.grad_steps)
    chains = (
        targets.chains(buffer, cfg.mean_rows_n_step, cfg.n_envs, idx, b["mean_row"])
        if cfg.mean_rows_n_step > 1
        else None
    )
    nxt = b  # where the target bootstraps: the next state, or the end of each row's chain
    if chains is not None:
        rows, length = chains
        last = rows.gather(1, (length - 1)[:, None]).squeeze(1)
        nxt = buffer.take(last, ("next_obs", "next_low", "next_high"))
    if cfg.deterministic_robot_target:
        a_r2 = state.robot.deterministic(nxt["next_obs"])
    else:
        a_r2 = state.robot.act(nxt["next_obs"], rng)
    if phase == "robot":  # the behaviour adversary of phase 1 is uniform in its box
        a_a2_unit = uniform(rng, cfg.batch_size, sp.adv_dim)
    else:
        a_a2_unit = state.adversary.act(nxt["next_obs"], rng)
    _, a_a2 = adv_to_full(sp, a_a2_unit, nxt["next_low"], nxt["next_high"])
    qt = _stacked(state.critic_target).twins(_critic_input(nxt["next_obs"], a_r2, a_a2))
    q_next = 0.5 * (qt[0] + qt[1]) + 0.5 * cfg.target_twin_weight * (qt[0] - qt[1]).abs()
    if chains is None:
        return targets.backup(cfg, b["l"], b["g"], q_next, b["terminal"], gamma)
    return targets.chain_backup(cfg, buffer, *chains, q_next, gamma)


def _actor_step(state: TrainState, cfg: SolverConfig, phase: str, b: dict[str, Tensor]) -> None:
    """The phase's actor step (the robot in "robot" and "alt_robot", else the adversary) and its temperature."""
    rng, sp, ch, step = state.training_envs().rng, state.spaces, state.chunk, f"gradient step {state.grad_steps}"
    target_h = cfg.target_entropy_per_dim
    if phase in ("robot", "alt_robot"):
        a_r, logp = state.robot.sample(b["obs"], rng)
        qa = _stacked(state.critic).twins(_critic_input(b["obs"], a_r, b["a_a"]), detached=True)
        loss = (torch.maximum(qa[0], qa[1]) + state.alpha("robot") * logp).mean()
        value = finite_scalar(loss, "robot actor loss", step)
        step_optimiser(state, cfg, "robot", loss, state.params["robot"])
        update_alpha(state, cfg, "robot", logp.detach(), target_h * sp.robot_dim)
        ch["robot_loss"] += value
        ch["n_robot"] += 1
    else:
        a_unit, logp = state.adversary.sample(b["obs"], rng)
        _, a_a = adv_to_full(sp, a_unit, b["low"], b["high"])
        qa = _stacked(state.critic).twins(_critic_input(b["obs"], b["a_r"], a_a), detached=True)
        loss = (-torch.minimum(qa[0], qa[1]) + state.alpha("adversary") * logp).mean()
        value = finite_scalar(loss, "adversary actor loss", step)
        step_optimiser(state, cfg, "adversary", loss, state.params["adversary"])
        update_alpha(state, cfg, "adversary", logp.detach(), target_h * sp.adv_dim)
        ch["adversary_loss"] += value
        ch["n_adversary"] += 1


def fast_update(state: TrainState, cfg: SolverConfig, phase: str) -> None:
    """One gradient step (the critic a `StackedTwinCritic`): critic always; the phase's actor (and
    temperature) every actor_every; the target critic's Polyak average."""
    buffer = state.training_envs().buffer
    idx = buffer.sample_index(cfg.batch_size, state.training_envs().rng)
    b = buffer.take(idx)
    y = _critic_targets(state, cfg, phase, idx, b)
    q = _stacked(state.critic).twins(_critic_input(b["obs"], b["a_r"], b["a_a"]))
    loss_c = critic_loss(q, y)
    value_c = finite_scalar(loss_c, "critic loss", f"gradient step {state.grad_steps}")  # checked before the step
    step_optimiser(state, cfg, "critic", loss_c, state.params["critic"])
    ch = state.chunk
    ch["critic_loss"] += value_c
    ch["q_mean"] += float(q[0].detach().mean())
    ch["n_critic"] += 1
    if state.grad_steps % cfg.actor_every == 0:
        _actor_step(state, cfg, phase, b)
    with torch.no_grad():
        torch._foreach_lerp_(state.params["critic_target"], state.params["critic"], cfg.tau)
    state.grad_steps += 1
