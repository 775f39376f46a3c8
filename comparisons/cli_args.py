"""Argument types and checks shared by the `slide` commands: each fails before any work, in one line
that names the flag and what is wrong."""

from __future__ import annotations

import argparse
import os
import shlex
from pathlib import Path


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


SEED_MAX = 2**63 - 1  # torch.Generator.manual_seed takes a 64-bit integer


def seed_int(text: str) -> int:
    """An argparse type: a seed in [0, 2**63 - 1], with a message that names the range."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer seed, got {text!r}") from None
    if not 0 <= v <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"a seed must lie in [0, 2**63 - 1], got {v}")
    return v


def check_output_file(path: str | None, flag: str) -> None:
    """Fail before any work if `path` cannot be written as a file: it names a folder, or a folder on
    its way is a file (the work would otherwise run, then end in a traceback)."""
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{flag} {path} is a folder; give a file path")
    parent = p.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{flag} {path}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK):
        raise ValueError(f"{flag} {path}: {parent} is not writable")


def check_output_dir(path: str | None, flag: str) -> None:
    """Fail before any work if `path` cannot be a folder (it, or a folder on its way, is a file)."""
    if path is None:
        return
    p = Path(path)
    while not p.exists():
        p = p.parent
    if not p.is_dir():
        raise ValueError(f"{flag} {path}: {p} is a file, not a folder")


def command_line(name: str, a: argparse.Namespace, add_args, always=("data", "out"), every: bool = False) -> str:
    """The `slide NAME ...` command that reproduces a run, rebuilt from its parsed options: the
    inputs and outputs (`always`), required options and those that differ from their defaults
    (with `every`, every option that has a value)."""
    p = argparse.ArgumentParser()
    add_args(p)
    parts = ["slide", name]
    for act in p._actions:
        if not act.option_strings or act.dest == "help":
            continue
        v = getattr(a, act.dest, None)
        if v is not None and (every or act.required or act.dest in always or v != act.default):
            parts += [act.option_strings[0], shlex.quote(str(v))]
    return " ".join(parts)
