"""Training fails closed: a non-finite loss or parameter stops a run with an error naming the step
and the term, before anything is written from it (the last good checkpoint stays as it was).

The losses are checked on the scalars the trainers already read back for their logs, so the check
adds no device synchronisation; parameters are checked where they are written (a checkpoint)."""

from __future__ import annotations

import math

import torch

__all__ = ["TrainingDiverged", "finite_scalar", "check_finite_parameters"]


class TrainingDiverged(ValueError):
    """A training run produced a NaN or infinite loss or parameter."""


def _stop(where: str, what: str) -> TrainingDiverged:
    return TrainingDiverged(
        f"training diverged at {where}: {what}; stopped without writing a checkpoint or export from it "
        "(an earlier checkpoint is kept): lower the learning rates or check the config"
    )


def finite_scalar(loss: torch.Tensor | float, term: str, where: str) -> float:
    """The scalar (a loss, a temperature) as a float, or TrainingDiverged naming `term` (e.g. "critic
    loss") and `where` (e.g. "gradient step 12") when it is NaN or infinite."""
    value = float(loss.detach()) if isinstance(loss, torch.Tensor) else float(loss)
    if not math.isfinite(value):
        raise _stop(where, f"the {term} is {value}")
    return value


def check_finite_parameters(groups: dict, where: str) -> None:
    """TrainingDiverged unless every floating tensor of every group (name -> module, tensor, or list
    of tensors) is finite; the message counts the non-finite entries per group."""
    bad = []
    for name, group in groups.items():
        if isinstance(group, torch.nn.Module):
            tensors = list(group.state_dict().values())
        else:
            tensors = list(group) if isinstance(group, (list, tuple)) else [group]
        n = sum(int((~torch.isfinite(t.detach())).sum()) for t in tensors if t.is_floating_point())
        if n:
            bad.append(f"{n} non-finite values in {name}")
    if bad:
        raise _stop(where, ", ".join(bad))
