"""How many threads a training uses, and the thread pools set for it.

A training's gradient step is matrix products of 256-wide layers, which a second core speeds up
(docs/research-log.md, twentieth session: 1.5-1.8x per gradient step on 2 cores), so
`slide train-policy` runs torch on every core it may use unless told otherwise. numpy's OpenBLAS
is held to one thread meanwhile: the game's numpy products are small, and with its own two threads
a shortened SLIDE run took 73 s against 65 s. The thread count changes the floats (how products
are split), so it is recorded with the run and a resumed run keeps it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import torch
from threadpoolctl import threadpool_limits

__all__ = ["default_threads", "env_threads", "check_threads", "training_threads"]


def env_threads() -> int | None:
    """OMP_NUM_THREADS as a thread count, None where it is unset. Set, it must be a positive integer
    (an empty, fractional, list or zero value is a ValueError naming it, not a silent default)."""
    env = os.environ.get("OMP_NUM_THREADS")
    if env is None:
        return None
    text = env.strip()
    return check_threads(int(text) if text.isdigit() else env, "OMP_NUM_THREADS")


def default_threads() -> int:
    """OMP_NUM_THREADS if set, else the cores this process may run on."""
    env = env_threads()
    if env is not None:
        return env
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def check_threads(n, source: str = "threads") -> int:
    """`n` as a positive thread count, or a ValueError naming `source`."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"{source} must be a positive integer (a torch thread count), got {n!r}")
    return n


@contextmanager
def training_threads(n: int) -> Iterator[None]:
    """torch on `n` threads and numpy's BLAS on one, restored afterwards."""
    check_threads(n)
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        torch.set_num_threads(before)
