"""Tiny jobs for the task-graph tests, named `graph_jobs:NAME` in a task (a spawned worker imports
this module as the test process does: its sys.path is the test process's)."""

from __future__ import annotations

import os
import time
from pathlib import Path


def append(p: dict) -> None:
    """Append p['line'] to p['file'] with the pid and the start and end times, after waiting p.get('sleep', 0) s."""
    start = time.time()
    time.sleep(p.get("sleep", 0.0))
    with open(p["file"], "a") as f:
        f.write(f"{p['line']} {os.getpid()} {start:.3f} {time.time():.3f}\n")


def fail(p: dict) -> None:
    raise ValueError(f"{p['what']} broke\nsecond line")


def touch(p: dict) -> None:
    Path(p["file"]).write_text("made")
