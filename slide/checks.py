"""Checks of the integer settings of configs and commands: counts and seeds, by name.

Real-valued settings use `safefilters.interface.check_number` (finite, in range); these are its
integer companions, so that a config refuses 1.5 epochs or a seed torch cannot take at construction.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SEED_MAX", "check_count", "check_seed"]

SEED_MAX = 2**63 - 1  # torch.Generator.manual_seed takes a 64-bit integer


def check_count(name: str, value, low: int = 1) -> int:
    """`value` as an integer >= `low`, or a ValueError naming `name`."""
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    if not ok or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def check_seed(name: str, value) -> int:
    """`value` as a seed in [0, 2**63 - 1], or a ValueError naming `name` and the range."""
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    if not ok or not 0 <= value <= SEED_MAX:
        raise ValueError(f"{name}: a seed must be an integer in [0, 2**63 - 1], got {value!r}")
    return int(value)
