"""Argument types and checks shared by the `slide` commands: each fails before any work, in one line
that names the flag and what is wrong.

`check_outputs` is the one check of a command's output paths (kind, writability, the shipped
checkpoints, collisions between them); the guard it returns removes, if the command then fails, the
outputs the command created."""

from __future__ import annotations

import argparse
import math
import os
import shlex
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from safefilters.interface import check_number
from slide.checks import SEED_MAX, check_device, check_fits_memory

__all__ = [
    "positive_int",
    "seed_int",
    "number",
    "DefaultsHelpFormatter",
    "SEED_MAX",
    "check_fits_memory",
    "check_device",
    "Output",
    "OutputGuard",
    "check_outputs",
    "command_line",
    "add_solver_options",
]


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def seed_int(text: str) -> int:
    """An argparse type: a seed in [0, 2**63 - 1], with a message that names the range."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer seed, got {text!r}") from None
    if not 0 <= v <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"a seed must lie in [0, 2**63 - 1], got {v}")
    return v


def number(kind: type = float, low: float = -math.inf, strict_low: bool = False, high: float = math.inf):
    """An argparse type: a finite `kind` (int or float) in range, checked by
    safefilters.interface.check_number (so inf and nan are refused like any value out of range)."""

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        try:
            check_number("the value", v, low, strict_low, high)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
        return v

    parse.__name__ = kind.__name__
    return parse


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """`--help` with each option's default, except where there is none to show (None, a flag's
    False, an empty list) or the help text already says it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if not action.option_strings or d is None or d is False or d == [] or d is argparse.SUPPRESS:
            return text
        return text if "default" in text else f"{text} (default: %(default)s)"


@dataclass(frozen=True)
class Output:
    """One output path of a command. `kind`: "file" or "dir". `exists`: True when it must exist already
    (a folder the command adds to), False when it must not, None when either will do. `keep_partial`:
    a failed command leaves what it wrote there (a run folder a later `--resume` continues)."""

    flag: str
    path: str | os.PathLike | None
    kind: str = "file"
    exists: bool | None = None
    keep_partial: bool = False


class OutputGuard:
    """Removes, when the command in its `with` block fails, what it created of its outputs: each
    output that did not exist when it was checked, then the folders made on its way while they are
    empty (a folder that something else wrote into meanwhile stays)."""

    def __init__(self, created: list[tuple[Path, list[Path]]]):
        self.created = created  # (output, the missing folders above it, nearest first)

    def __enter__(self) -> OutputGuard:
        return self

    def __exit__(self, exc_type, exc, tb) -> Literal[False]:
        if exc_type is not None:
            for p, folders in self.created:
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p, ignore_errors=True)
                else:
                    p.unlink(missing_ok=True)
                for folder in folders:
                    try:
                        folder.rmdir()
                    except OSError:  # not empty (or gone): leave it
                        break
        return False


def _nearest_existing(p: Path) -> Path:
    """`p`, or the nearest folder above it that exists; the topmost missing one is its child on the way."""
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _probe_write(folder: Path, what: str) -> None:
    """Create and delete a file in `folder`: the real test of writability (permissions, read-only
    mounts, quotas), which os.access does not make."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".slide-write-probe-")
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise ValueError(f"{what}: cannot write in {folder} ({e.strerror or e})") from None


def _check_one(o: Output, overwrite_shipped: bool | None) -> tuple[Path, list[Path]] | None:
    """Check one output; return what a failed command should remove (None: nothing it creates)."""
    from slide.paths import checkpoints_root, inside_shipped

    assert o.path is not None  # check_outputs passes only the outputs given a path
    p, what = Path(o.path), f"{o.flag} {o.path}"
    if o.kind not in ("file", "dir"):
        raise ValueError(f"Output.kind must be 'file' or 'dir', got {o.kind!r}")
    if inside_shipped(p) and not overwrite_shipped:
        how = "pass --overwrite-shipped to replace them, or" if overwrite_shipped is not None else "please"
        raise ValueError(f"{what} is inside the shipped checkpoints ({checkpoints_root()}); {how} choose another path")
    if p.exists():
        if o.exists is False:
            raise ValueError(f"{what} exists already; remove it or choose another path")
        if o.kind == "file" and p.is_dir():
            raise ValueError(f"{what} is a folder; give a file path")
        if o.kind == "dir" and not p.is_dir():
            raise ValueError(f"{what} is a file, not a folder")
        if o.kind == "file" and not os.access(p, os.W_OK):
            raise ValueError(f"{what} is read-only")
    elif o.exists:
        raise ValueError(f"{what} does not exist")
    # the folder the output goes into (a folder output: itself, where it exists), or the nearest above
    base = _nearest_existing(p if o.kind == "dir" else p.parent)
    if not base.is_dir():
        raise ValueError(f"{what}: {base} is a file, not a folder")
    _probe_write(base, what)
    if p.exists() or o.keep_partial:
        return None
    folders, q = [], p.parent
    while q != base and q.resolve() != base.resolve():
        folders.append(q)
        q = q.parent
    return p, folders


def check_outputs(outputs: list[Output], overwrite_shipped: bool | None = None) -> OutputGuard:
    """Check every output of a command before it does any work; raise a ValueError naming the flag.

    Each output must be of its kind (a file, a folder) and exist or not as asked; the folder it goes
    into must take a real write; none may be inside the shipped checkpoints (slide.paths) unless
    `overwrite_shipped` (None: the command has no such option); no two may be the same path. Use the
    returned guard around the work: `with check_outputs([...]): ...`."""
    given = [o for o in outputs if o.path is not None]
    seen: dict[Path, str] = {}
    for o in given:
        assert o.path is not None  # as `given` holds only those
        key = Path(o.path).resolve()
        if key in seen:
            raise ValueError(f"{seen[key]} and {o.flag} both name {o.path}; give each output its own path")
        seen[key] = o.flag
    created = [c for o in given if (c := _check_one(o, overwrite_shipped)) is not None]
    return OutputGuard(created)


class _SolverField(argparse.Action):
    """`--section.field VALUE`: appended to the `--set` list as `section.field=VALUE` (parsed with it)."""

    def __call__(self, parser, namespace, values, option_string=None):
        namespace.settings = [*(getattr(namespace, "settings", None) or []), f"{self.const}={values}"]


def add_solver_options(p: argparse.ArgumentParser, set_help: str) -> None:
    """`--set KEY=VALUE` (repeatable; `set_help` says what it sets), and one option per SolverConfig
    section field, generated from the config (`--networks.hidden 128`) and grouped by section; each is
    a `--set section.field=VALUE`, applied in command-line order with them (into `settings`)."""
    import dataclasses

    from slide.presets import PRESETS
    from slide.reach_avoid.config import SECTIONS

    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="settings", help=set_help)

    for section, cls in SECTIONS.items():
        group = p.add_argument_group(f"solver settings: {section}", f"fields of SolverConfig.{section}")
        for f in dataclasses.fields(cls):
            name = f"{section}.{f.name}"
            group.add_argument(
                f"--{name}",
                action=_SolverField,
                dest="settings",
                default=argparse.SUPPRESS,
                const=name,
                metavar=str(f.type).upper(),
                help=f"{f.metadata['help']} (default: the preset's; "
                + ", ".join(f"{k} {getattr(c, f.name)!r}" for k, c in PRESETS.items())
                + ")",
            )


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
