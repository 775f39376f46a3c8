"""The twin critic as one batched network: both Q networks' layers stacked, one batched matmul each.

`StackedTwinCritic` computes what `networks.TwinCritic` computes (two independent MLPs on
``[obs, a_R, a_A]``), but keeps layer ``l``'s weights of both twins in one ``(2, out, in)``
parameter and evaluates both twins with one ``torch.baddbmm`` per layer instead of two ``addmm``:
half the kernel launches, half the optimiser and Polyak tensors, in-place activations. Its state
dict is `TwinCritic`'s (keys ``q1.0.weight`` ... ``q2.<2 depth>.bias``), so checkpoints written by
either layout load into both; `optimizer_state_to_reference` / `optimizer_state_from_reference`
convert an Adam state dict between the two parameter orders (exact: a stack and its inverse).
It is initialised from a `TwinCritic` built with the same random draws, so a seed gives the same
starting weights in either layout.
"""

from __future__ import annotations

from typing import cast

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from .networks import TwinCritic

__all__ = ["StackedLinear", "StackedTwinCritic", "optimizer_state_to_reference", "optimizer_state_from_reference"]

# activations applied in place to a fresh batched-matmul output (autograd keeps what each needs);
# silu needs its input for the backward, so it runs out of place
_ACT = {"relu": torch.relu_, "tanh": torch.tanh_, "elu": lambda h: F.elu(h, inplace=True), "silu": F.silu}
_REF_ACT = {"relu": torch.relu, "tanh": torch.tanh, "elu": F.elu, "silu": F.silu}  # as nn.ReLU etc.


class StackedLinear(nn.Module):
    """Layer ``l`` of both twins: weight ``(2, out, in)``, bias ``(2, out)``."""

    def __init__(self, a: nn.Linear, b: nn.Linear) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.stack([a.weight.detach(), b.weight.detach()]).clone())
        self.bias = nn.Parameter(torch.stack([a.bias.detach(), b.bias.detach()]).clone())


class StackedTwinCritic(nn.Module):
    """Two Q networks on ``[obs, a_R, a_A]`` evaluated as one batched network (see module doc)."""

    def __init__(
        self, obs_dim: int, robot_dim: int, adv_dim: int, hidden: int, depth: int, activation: str = "relu"
    ) -> None:
        super().__init__()
        ref = TwinCritic(obs_dim, robot_dim, adv_dim, hidden, depth, activation)  # the same init draws
        self.depth, self.activation = depth, activation
        self._act = _ACT[activation]
        lin1 = [m for m in ref.q1 if isinstance(m, nn.Linear)]
        lin2 = [m for m in ref.q2 if isinstance(m, nn.Linear)]
        self.layers = nn.ModuleList(StackedLinear(a, b) for a, b in zip(lin1, lin2))
        self._register_state_dict_hook(_to_reference_keys)
        self._register_load_state_dict_pre_hook(self._from_reference_keys)

    def twins(self, x: Tensor, detached: bool = False) -> Tensor:
        """Both twins' values ``(2, n)`` of critic inputs ``x`` ``(n, d)``; ``detached`` uses the
        weights without recording their gradients (actor losses: the critic is not trained)."""
        n = x.shape[0]
        h = x.unsqueeze(0).expand(2, n, x.shape[1])
        last = len(self.layers) - 1
        for i, layer in enumerate(cast("list[StackedLinear]", self.layers)):
            w, b = (layer.weight.detach(), layer.bias.detach()) if detached else (layer.weight, layer.bias)
            h = torch.baddbmm(b.unsqueeze(1), h, w.transpose(1, 2))
            if i < last:
                h = self._act(h)
        return h.squeeze(-1)

    def forward(self, obs: Tensor, a_r: Tensor, a_a: Tensor) -> tuple[Tensor, Tensor]:
        """(Q1, Q2), each ``(n,)``, twin by twin with `TwinCritic`'s kernels (bitwise its numbers:
        what deployment queries); the update calls the batched `twins` instead."""
        x = torch.cat([obs, a_r, a_a], dim=-1)
        last = len(self.layers) - 1
        out = []
        for k in (0, 1):
            h = x
            for i, layer in enumerate(cast("list[StackedLinear]", self.layers)):
                h = F.linear(h, layer.weight[k], layer.bias[k])
                if i < last:
                    h = _REF_ACT[self.activation](h)
            out.append(h.squeeze(-1))
        return out[0], out[1]

    def to_reference(self) -> TwinCritic:
        """A `TwinCritic` with these weights (the reference layout)."""
        w = cast(StackedLinear, self.layers[0]).weight
        ref = TwinCritic(w.shape[2], 0, 0, w.shape[1], self.depth, self.activation).to(w.device)
        ref.load_state_dict(self.state_dict())
        return ref

    def _from_reference_keys(self, state_dict: dict, prefix: str, *args: object) -> None:
        """Load hook: a `TwinCritic` state dict's per-twin tensors, stacked into this layout."""
        for i in range(len(self.layers)):
            for kind in ("weight", "bias"):
                k1, k2 = f"{prefix}q1.{2 * i}.{kind}", f"{prefix}q2.{2 * i}.{kind}"
                if k1 in state_dict and k2 in state_dict:
                    state_dict[f"{prefix}layers.{i}.{kind}"] = torch.stack([state_dict.pop(k1), state_dict.pop(k2)])


def _to_reference_keys(module: StackedTwinCritic, state_dict: dict, prefix: str, local_metadata: dict) -> None:
    """State-dict hook: write `TwinCritic`'s keys (each twin's tensor a contiguous copy)."""
    for i in range(len(module.layers)):
        for kind in ("weight", "bias"):
            t = state_dict.pop(f"{prefix}layers.{i}.{kind}")
            state_dict[f"{prefix}q1.{2 * i}.{kind}"] = t[0].clone()
            state_dict[f"{prefix}q2.{2 * i}.{kind}"] = t[1].clone()
    # TwinCritic's key order: every q1 tensor, then every q2 tensor
    keys = [k for k in list(state_dict) if k.startswith(prefix + "q1.")] + [
        k for k in list(state_dict) if k.startswith(prefix + "q2.")
    ]
    for k in keys:
        state_dict[k] = state_dict.pop(k)


_DEFAULT_GROUP = {"foreach": None, "fused": None}  # a default torch.optim.Adam's kernel choices


def optimizer_state_to_reference(sd: dict, n_layers: int) -> dict:
    """An Adam state dict of a `StackedTwinCritic` (params: per layer weight, bias) in `TwinCritic`'s
    parameter order (q1's tensors, then q2's), with a default Adam's kernel options."""
    per = 2 * n_layers
    state = {}
    for j, st in sd["state"].items():
        for k in (0, 1):
            state[k * per + int(j)] = {name: (v[k].clone() if name != "step" else v.clone()) for name, v in st.items()}
    groups = [dict(g, **_DEFAULT_GROUP, params=list(range(2 * per))) for g in sd["param_groups"]]
    return {"state": state, "param_groups": groups}


def optimizer_state_from_reference(sd: dict, n_layers: int, options: dict) -> dict:
    """The inverse of `optimizer_state_to_reference`, with this solver's kernel `options`."""
    per = 2 * n_layers
    state = {}
    for j in range(per):
        if j in sd["state"] and j + per in sd["state"]:
            a, b = sd["state"][j], sd["state"][j + per]
            state[j] = {name: (torch.stack([a[name], b[name]]) if name != "step" else a[name].clone()) for name in a}
    groups = [dict(g, **options, params=list(range(per))) for g in sd["param_groups"]]
    return {"state": state, "param_groups": groups}
