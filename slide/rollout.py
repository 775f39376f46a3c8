"""The one rollout engine: step a batch of trials, end each at its first event, record, call hooks.

Every multi-step rollout of the project runs through `rollout`: the closed loop of `slide evaluate`
(comparisons.evaluate), the policy-against-adversary rollouts of `slide verify` (comparisons.verify),
the training leaderboard's paired evaluations (slide.reach_avoid.leaderboard) and the interaction data
(slide.data, a fixed horizon without events). The Gymnasium env ends its one-trial episodes with the
same `episode_events`. A caller supplies what differs between them, as functions:

- `step(k, x, active) -> x_next`: everything that acts at control step k (the controller or policy,
  the human or adversary, the dynamics, the caller's own bookkeeping such as filter reports);
- `margins(x) -> (failure, target)`: the failure margin g (> 0: collision) and target margin l (<= 0:
  reached) of each trial, or None for a fixed horizon;
- `record(k, x)`: sees the state after control step k (k = 1 ... steps), e.g. to keep a trajectory.

The engine owns the rest: a trial that ended keeps its last state (`x` is frozen where it is not
active), a collision ends a trial first and a reach counts only without one (`episode_events`), the
step a trial ended at, and stopping once no trial is running.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import torch

__all__ = ["Episodes", "episode_events", "rollout"]

Margins = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def episode_events(
    failure: torch.Tensor, target: torch.Tensor, active: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """(collided, reached) among the running trials, from their failure margins g and target margins l:
    g > 0 is a collision and ends a trial first; l <= 0 is a reach and counts only without one (the one
    definition of a trial's end, shared by every rollout). A NaN g counts as a collision: a state whose
    clearance cannot be computed is never counted safe."""
    hit = active & ~(failure <= 0)
    return hit, active & ~hit & (target <= 0)


@dataclass
class Episodes:
    """How each trial of a batch stands: running, and if not, how and when it ended."""

    active: torch.Tensor  # (B,) bool: still running
    collision: torch.Tensor  # (B,) bool: ended by a collision
    completion: torch.Tensor  # (B,) bool: ended by reaching its target (without a collision)
    end_step: torch.Tensor  # (B,) long: the control step it ended at (the horizon for a timeout)

    @classmethod
    def start(cls, n: int, steps: int, device: torch.device | str | None = None) -> Episodes:
        """n running trials of at most `steps` control steps."""

        def flags(value: bool) -> torch.Tensor:
            return torch.full((n,), value, dtype=torch.bool, device=device)

        return cls(
            flags(True), flags(False), flags(False), torch.full((n,), int(steps), dtype=torch.long, device=device)
        )

    def end(self, hit: torch.Tensor, reached: torch.Tensor, step: int) -> None:
        """Close the trials that collided (`hit`) or reached (`reached`) at control step `step`."""
        self.collision |= hit
        self.completion |= reached
        done = hit | reached
        self.end_step = torch.where(done, torch.full_like(self.end_step, step), self.end_step)
        self.active &= ~done

    def close_at(self, margins: Margins, x: torch.Tensor, step: int) -> None:
        """`end` with the events (`episode_events`) of the running trials at states x."""
        failure, target = margins(x)
        self.end(*episode_events(failure, target, self.active), step)


def rollout(
    x: torch.Tensor,
    steps: int,
    step: Callable[[int, torch.Tensor, torch.Tensor], torch.Tensor],
    margins: Margins | None = None,
    record: Callable[[int, torch.Tensor], None] | None = None,
    check_start: bool = False,
    ticks: Iterable[int] | None = None,
) -> tuple[Episodes, torch.Tensor]:
    """Run a batch of trials from states x (B, n) for at most `steps` control steps; return how each
    ended and the final states (each trial's at its end).

    `step`, `margins` and `record` are described in the module docstring; `step` gets a copy of the
    running mask. `check_start`: also end trials whose start state already collides or reaches (at step
    0). `ticks`: the control steps to run (default range(steps); e.g. a progress bar over them)."""
    episodes = Episodes.start(x.shape[0], steps, x.device)
    if check_start and margins is not None:
        episodes.close_at(margins, x, 0)
        if not episodes.active.any():
            return episodes, x
    for k in range(steps) if ticks is None else ticks:
        x_next = step(k, x, episodes.active.clone())
        x = torch.where(episodes.active[:, None], x_next, x)
        if margins is not None:
            episodes.close_at(margins, x, k + 1)
        if record is not None:
            record(k + 1, x)
        if margins is not None and not episodes.active.any():
            break
    return episodes, x
