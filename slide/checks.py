"""Checks of the integer settings of configs and commands (counts and seeds, by name) and of what a
setting asks of this machine (memory, torch device).

Real-valued settings use `safefilters.interface.check_number` (finite, in range); these are its
integer companions, so that a config refuses 1.5 epochs or a seed torch cannot take at construction.
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["SEED_MAX", "check_count", "check_seed", "machine_memory", "check_fits_memory", "check_device"]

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


def machine_memory() -> int:
    """This machine's physical memory in bytes."""
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_fits_memory(flag: str, count: int, bytes_each: int, share: float = 0.25) -> None:
    """Refuse a count whose working memory (`bytes_each` per item, an estimate) exceeds `share` of the
    machine's memory, before anything is allocated."""
    total, need = machine_memory(), count * bytes_each
    if need > share * total:
        raise ValueError(
            f"{flag} {count} needs about {need / 2**30:.1f} GiB (about {bytes_each / 1024:.0f} KiB each), over "
            f"{share:.0%} of this machine's {total / 2**30:.1f} GiB memory; use at most "
            f"{int(share * total) // bytes_each}"
        )


def check_device(flag: str, name: str) -> str:
    """A torch device this machine has (cpu; cuda[:i] with a GPU of that index; mps where available),
    or a ValueError naming `flag`."""
    import torch

    try:
        dev = torch.device(name)
    except (RuntimeError, TypeError):
        raise ValueError(f"{flag} {name!r} is not a torch device; use cpu or cuda (cuda:0, ...)") from None
    if dev.type == "cuda":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0 or (dev.index or 0) >= n:
            have = f"{n} CUDA GPU(s)" if n else "no usable CUDA GPU (torch.cuda.is_available() is False)"
            raise ValueError(f"{flag} {name!r}: this machine has {have}; use cpu")
    elif dev.type == "mps":
        if not torch.backends.mps.is_available():
            raise ValueError(f"{flag} {name!r}: MPS is not available on this machine; use cpu")
    elif dev.type != "cpu":
        raise ValueError(f"{flag} {name!r}: only cpu, cuda and mps devices are supported")
    return name
