"""The two-player reach-avoid game interface the solver trains on (it knows nothing of arms).

A game is batched over a leading dimension ``n`` and must be *stateless*: everything that
changes during an episode lives in the ``state`` tensor, so the solver can reset rows in place,
checkpoint them and resume.  Sign conventions (paper Sec. III, ISAACS):

* target ``T = {x : l(x) <= 0}``, failure ``F = {x : g(x) > 0}``;
* the robot (minimiser) wins if it reaches ``T`` without entering ``F`` before; value ``V <= 0``.

Actions are physical (e.g. N·m).  The robot's box is fixed; the adversary's box may vary per
state (Robust-RA: the full box; Marginal-RA / SLIDE: a box inferred from a predictor), but must
always lie inside ``adversary_full_box()``, which the solver uses only to scale critic inputs.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch
from torch import Tensor

__all__ = ["ReachAvoidGame", "validate_game"]


@runtime_checkable
class ReachAvoidGame(Protocol):
    """Batched, stateless two-player reach-avoid game over torch tensors (float32, one device)."""

    obs_dim: int  # size of observe(state)[i]
    robot_action_dim: int
    adversary_action_dim: int
    max_steps: int  # episode time limit in steps (a truncation, not a terminal)

    def robot_box(self) -> tuple[Tensor, Tensor]:
        """(low, high) of the robot's actions, each of shape (robot_action_dim,)."""
        ...

    def adversary_full_box(self) -> tuple[Tensor, Tensor]:
        """(low, high), shape (adversary_action_dim,): a fixed box containing every per-state box."""
        ...

    def reset(self, n: int, generator: torch.Generator) -> Tensor:
        """n fresh initial states (n, state_dim), drawn only from ``generator``."""
        ...

    def step(self, state: Tensor, u_robot: Tensor, u_adv: Tensor) -> Tensor:
        """Deterministic dynamics: next state (n, state_dim) from physical actions."""
        ...

    def observe(self, state: Tensor) -> Tensor:
        """Network input (n, obs_dim)."""
        ...

    def target_margin(self, state: Tensor) -> Tensor:
        """l(x), shape (n,); the target is l <= 0."""
        ...

    def failure_margin(self, state: Tensor) -> Tensor:
        """g(x), shape (n,); failure is g > 0."""
        ...

    def adversary_box(self, state: Tensor) -> tuple[Tensor, Tensor]:
        """The adversary's admissible (low, high) at each state, each (n, adversary_action_dim)."""
        ...


def _check(name: str, t: object, shape: tuple[int, ...]) -> None:
    if not isinstance(t, Tensor):
        raise ValueError(f"game.{name} must return a torch.Tensor, got {type(t).__name__}")
    if tuple(t.shape) != shape:
        raise ValueError(f"game.{name} returned shape {tuple(t.shape)}, expected {shape}")
    if not torch.isfinite(t).all():
        raise ValueError(f"game.{name} returned non-finite values")


def validate_game(game: ReachAvoidGame, n: int = 4, seed: int = 0) -> None:
    """Call every method of ``game`` on a small batch and raise ValueError on a broken contract."""
    for attr in ("obs_dim", "robot_action_dim", "adversary_action_dim", "max_steps"):
        v = getattr(game, attr, None)
        if not isinstance(v, int) or v <= 0:
            raise ValueError(f"game.{attr} must be a positive int, got {v!r}")
    rl, rh = game.robot_box()
    _check("robot_box()[0]", rl, (game.robot_action_dim,))
    _check("robot_box()[1]", rh, (game.robot_action_dim,))
    if not (rh > rl).all():
        raise ValueError("game.robot_box() must have high > low in every dimension")
    fl, fh = game.adversary_full_box()
    _check("adversary_full_box()[0]", fl, (game.adversary_action_dim,))
    _check("adversary_full_box()[1]", fh, (game.adversary_action_dim,))
    if not (fh > fl).all():
        raise ValueError("game.adversary_full_box() must have high > low in every dimension")
    gen = torch.Generator().manual_seed(seed)
    s = game.reset(n, gen)
    if not isinstance(s, Tensor) or s.ndim != 2 or s.shape[0] != n:
        raise ValueError(f"game.reset(n) must return a tensor (n, state_dim), got {getattr(s, 'shape', s)}")
    _check("observe", game.observe(s), (n, game.obs_dim))
    _check("target_margin", game.target_margin(s), (n,))
    _check("failure_margin", game.failure_margin(s), (n,))
    lo, hi = game.adversary_box(s)
    _check("adversary_box()[0]", lo, (n, game.adversary_action_dim))
    _check("adversary_box()[1]", hi, (n, game.adversary_action_dim))
    tol = 1e-5
    if not ((lo <= hi + tol).all() and (lo >= fl - tol).all() and (hi <= fh + tol).all()):
        raise ValueError("game.adversary_box() must satisfy full_low <= low <= high <= full_high")
    u_r = (rl + rh).expand(n, -1) / 2
    u_a = (lo + hi) / 2
    s2 = game.step(s, u_r, u_a)
    _check("step", s2, tuple(s.shape))
