"""The metrics log: one JSON record per line, appended as training goes and cut back on resume."""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..io import atomic_write_text, to_json

__all__ = ["append_jsonl", "read_jsonl", "truncate_jsonl"]


def append_jsonl(path: str | os.PathLike, record: dict) -> None:
    """Append one JSON record as a line (creating parent folders)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with p.open("a") as f:
        f.write(to_json(record, p, sort_keys=True) + "\n")


def read_jsonl(path: str | os.PathLike) -> list[dict]:
    """The records of a log ([] where there is none); a torn last line (a kill mid-write) is skipped."""
    p = Path(path)
    if not p.is_file():
        return []
    out = []
    for line in p.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def truncate_jsonl(path: str | os.PathLike, grad_steps: int) -> int:
    """Keep only the records up to gradient step `grad_steps` (a checkpoint's), rewritten atomically,
    so a resumed run does not log the steps after its checkpoint twice. Returns the records dropped."""
    p = Path(path)
    if not p.is_file():
        return 0
    lines = p.read_text().splitlines()
    keep = []
    for line in lines:
        try:
            if json.loads(line)["grad_steps"] <= grad_steps:
                keep.append(line)
        except (json.JSONDecodeError, KeyError, TypeError):
            continue
    if len(keep) != len(lines):
        atomic_write_text(p, "".join(s + "\n" for s in keep))
    return len(lines) - len(keep)
