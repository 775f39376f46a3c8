"""MLPs for the reach-avoid solver: a twin critic Q(obs, u_R, u_A) and squashed-Gaussian actors.

Actors act in the normalised space ``a in [-1, 1]^d`` (tanh output); ``to_box`` maps ``a``
affinely into a (possibly per-state) physical box, which is the projection of the paper's Sec. IV.
The critic sees actions normalised by the fixed boxes (robot box, adversary full box).
"""

from __future__ import annotations

import copy
import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F

__all__ = ["mlp", "TwinCritic", "SquashedGaussianActor", "to_box", "from_box"]

_ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "silu": nn.SiLU}
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


def mlp(in_dim: int, out_dim: int, hidden: int, depth: int, activation: str = "relu") -> nn.Sequential:
    """``depth`` hidden layers of width ``hidden`` and a linear output layer."""
    if activation not in _ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}")
    if hidden < 1 or depth < 1:
        raise ValueError(f"hidden and depth must be >= 1, got hidden={hidden}, depth={depth}")
    layers: list[nn.Module] = []
    d = in_dim
    for _ in range(depth):
        layers += [nn.Linear(d, hidden), _ACTIVATIONS[activation]()]
        d = hidden
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


def to_box(a: Tensor, low: Tensor, high: Tensor) -> Tensor:
    """Affine map of ``a in [-1, 1]`` into ``[low, high]`` (broadcasting; per-state boxes allowed)."""
    return low + (a.clamp(-1.0, 1.0) + 1.0) * 0.5 * (high - low)


def from_box(u: Tensor, low: Tensor, high: Tensor) -> Tensor:
    """Inverse of ``to_box`` for a fixed box with ``high > low``."""
    return 2.0 * (u - low) / (high - low) - 1.0


class TwinCritic(nn.Module):
    """Two independent Q networks on ``[obs, a_R, a_A]`` (normalised actions)."""

    def __init__(
        self, obs_dim: int, robot_dim: int, adv_dim: int, hidden: int, depth: int, activation: str = "relu"
    ) -> None:
        super().__init__()
        d = obs_dim + robot_dim + adv_dim
        self.q1 = mlp(d, 1, hidden, depth, activation)
        self.q2 = mlp(d, 1, hidden, depth, activation)

    def forward(self, obs: Tensor, a_r: Tensor, a_a: Tensor) -> tuple[Tensor, Tensor]:
        x = torch.cat([obs, a_r, a_a], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


class SquashedGaussianActor(nn.Module):
    """SAC actor: Gaussian in pre-tanh space, squashed by tanh into [-1, 1]^d."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int, depth: int, activation: str = "relu") -> None:
        super().__init__()
        self.act_dim = act_dim
        self.net = mlp(obs_dim, 2 * act_dim, hidden, depth, activation)

    def _dist(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        mean, log_std = self.net(obs).chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def deterministic(self, obs: Tensor) -> Tensor:
        """The mode's squashed mean, tanh(mu(obs))."""
        return torch.tanh(self._dist(obs)[0])

    def _draw(self, obs: Tensor, generator: torch.Generator | None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """One reparameterised draw: the squashed action, its pre-tanh value, the noise and log σ."""
        mean, log_std = self._dist(obs)
        eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
        pre = mean + log_std.exp() * eps
        return torch.tanh(pre), pre, eps, log_std

    def act(self, obs: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """A sampled action alone: `sample`'s action, the same random draw, without its log-density."""
        return self._draw(obs, generator)[0]

    def sample(self, obs: Tensor, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Reparameterised sample ``a`` and its log-density in the squashed space, shape (n,)."""
        a, pre, eps, log_std = self._draw(obs, generator)
        # log N(pre) - log|d tanh/d pre|, with log(1 - tanh^2 x) = 2 (log 2 - x - softplus(-2x)).
        log_n = -0.5 * eps.pow(2) - log_std - 0.5 * math.log(2 * math.pi)
        log_jac = 2.0 * (math.log(2.0) - pre - F.softplus(-2.0 * pre))
        return a, (log_n - log_jac).sum(-1)


def average_weights(modules: list[nn.Module]) -> nn.Module:
    """A copy of the first module whose every parameter and buffer is the mean of the modules' own
    (all of one architecture): a weight average, as stochastic weight averaging takes one."""
    if not modules:
        raise ValueError("average_weights needs at least one module")
    sds = [m.state_dict() for m in modules]
    if any(sd.keys() != sds[0].keys() for sd in sds):
        raise ValueError("average_weights needs modules of one architecture")
    out = copy.deepcopy(modules[0])
    out.load_state_dict({k: torch.stack([sd[k].float() for sd in sds]).mean(0).to(sds[0][k].dtype) for k in sds[0]})
    return out
