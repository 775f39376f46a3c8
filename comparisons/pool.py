"""The spawned processes that run closed loops beside this one, started early when asked.

A command that will run closed loops on several cores calls `prestart` before its own imports: the
workers then import torch and the closed loop's modules (about 2.5 s each here) while this process
imports its own, instead of after. `take` hands the prestarted pool to the first run that wants one
of its size (comparisons.parallel), or makes a new one. This module imports nothing heavy.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from importlib import import_module
from multiprocessing import get_context

__all__ = ["default_workers", "prestart", "take"]

_prestarted: dict[int, ProcessPoolExecutor] = {}


def default_workers() -> int:
    """Every core this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _warm_up() -> None:
    """Import the closed loop's modules (by name: comparisons.parallel imports this module)."""
    import_module("comparisons.parallel")


def _new(processes: int) -> ProcessPoolExecutor:
    # spawned, not forked: torch's and OpenMP's thread pools do not survive a fork
    return ProcessPoolExecutor(processes, mp_context=get_context("spawn"))


def prestart(processes: int) -> None:
    """Start `processes` workers now, each importing the closed loop's modules (nothing if < 1)."""
    if processes < 1 or processes in _prestarted:
        return
    pool = _new(processes)
    for _ in range(processes):
        pool.submit(_warm_up)
    _prestarted[processes] = pool


def take(processes: int) -> ProcessPoolExecutor:
    """The pool prestarted with `processes` workers (once), else a new one; the caller shuts it down."""
    return _prestarted.pop(processes, None) or _new(processes)
