"""Artefact files: atomic writing, strict JSON, deterministic torch files, one error for bad content.

Everything goes to a temporary file in the destination folder, which is flushed to disk (fsync)
before `os.replace` renames it over the destination (atomic on POSIX); the folder is synced after
the rename so the new name survives a power cut too. A writer killed mid-way leaves at most a
temporary `.<stem>.*.tmp<suffix>` file (a folder for torch files), which
`slide.train_policy.remove_stale_temporaries` clears.

JSON is written strictly (`to_json`): a NaN or infinite number is an error naming the file and the
key, never `NaN`/`Infinity` in a file (which strict JSON readers refuse). `read_json` reads it back
as strictly. A torch file's zip entries are named after the file it is saved to, so torch files are
saved under one fixed name (`archive`, as `torch.save` names an in-memory buffer's) and renamed into
place: the same object saved twice gives the same bytes. Unusable content (empty, truncated, the
wrong type, a missing key, the wrong shape, non-finite weights) raises `ArtifactError`, whose
message names the file and what is wrong.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = [
    "ArtifactError",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_torch_save",
    "to_json",
    "undefined_as_null",
    "read_json",
    "require_keys",
    "refuse_nonfinite",
    "save_figure",
    "git_commit",
]


class ArtifactError(ValueError):
    """An artefact file (checkpoint, export, config, report) exists but its content is unusable; the
    message names the file and what is wrong with it."""


def _atomic(path: str | os.PathLike, write: Callable[[str], object]) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync(path.parent, directory=True)


def _fsync(path: str | os.PathLike, directory: bool = False) -> None:
    """Flush a file's (or a folder's entries') data to disk."""
    fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0))
    try:
        os.fsync(fd)
    except OSError:
        if not directory:  # some file systems cannot sync a folder; the rename itself is still atomic
            raise
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | os.PathLike, payload: bytes) -> None:
    _atomic(path, lambda tmp: Path(tmp).write_bytes(payload))


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    _atomic(path, lambda tmp: Path(tmp).write_text(text))


def _nonfinite_keys(obj, prefix: str = "") -> list[str]:
    """Dotted keys (list items as [i]) of the non-finite floats in a JSON-like object."""
    if isinstance(obj, float):
        return [] if math.isfinite(obj) else [prefix or "<value>"]
    if isinstance(obj, dict):
        return [k for key, v in obj.items() for k in _nonfinite_keys(v, f"{prefix}.{key}" if prefix else str(key))]
    if isinstance(obj, (list, tuple)):
        return [k for i, v in enumerate(obj) for k in _nonfinite_keys(v, f"{prefix}[{i}]")]
    return []


def to_json(obj, path: str | os.PathLike, **options) -> str:
    """`json.dumps(obj, allow_nan=False, **options)` for the file `path`; a NaN or infinite number
    raises a ValueError naming the file and the keys that hold one (strict JSON has neither)."""
    try:
        return json.dumps(obj, allow_nan=False, **options)
    except ValueError as e:
        bad = _nonfinite_keys(json.loads(json.dumps(obj, default=options.get("default"))))
        if not bad:
            raise
        shown = ", ".join(bad[:5]) + (", ..." if len(bad) > 5 else "")
        raise ValueError(f"{path}: refusing to write non-finite numbers (NaN or inf) at {shown}") from e


def undefined_as_null(obj):
    """A copy of a JSON-like object of statistics with each NaN or infinite float as None (JSON's
    null): for result tables, where NaN means a statistic is undefined (e.g. the mean completion
    time of no completed trial). Artefacts (configs, metas, logs) are written without it, strictly."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): undefined_as_null(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [undefined_as_null(v) for v in obj]
    return obj


def atomic_write_json(path: str | os.PathLike, obj, indent: int | None = 2, **options) -> None:
    """Write `obj` as strict JSON (see `to_json`) with a final newline, atomically."""
    atomic_write_text(path, to_json(obj, path, indent=indent, **options) + "\n")


def _refuse_constant(name: str):
    raise ValueError(f"non-finite number {name} (not JSON)")


def read_json(path: str | os.PathLike, what: str = "JSON file", kind: type = dict):
    """The JSON value in `path`, which must be a `kind` (default an object). Missing: FileNotFoundError;
    empty, invalid, non-finite numbers (NaN, Infinity) or another type: `ArtifactError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path} not found")
    text = path.read_text()
    if not text.strip():
        raise ArtifactError(f"{what} {path} is empty (an interrupted write?)")
    try:
        obj = json.loads(text, parse_constant=_refuse_constant)
    except ValueError as e:  # JSONDecodeError is a ValueError
        raise ArtifactError(f"{what} {path} is not valid JSON ({e})") from None
    if not isinstance(obj, kind):
        raise ArtifactError(f"{what} {path} holds {type(obj).__name__}, not a JSON {_JSON_NAMES.get(kind, kind)}")
    return obj


_JSON_NAMES: dict[type | tuple[type, ...], str] = {dict: "object", list: "array"}


def require_keys(
    obj, path: str | os.PathLike, keys, what: str = "JSON file", kind: type | tuple[type, ...] = dict
) -> None:
    """Refuse (ArtifactError) a JSON object from `path` that lacks one of `keys` or holds a non-`kind` there."""
    for key in keys:
        if key not in obj:
            raise ArtifactError(f"{what} {path} has no {key!r} entry")
        if not isinstance(obj[key], kind):
            raise ArtifactError(
                f"{what} {path}: {key!r} holds {type(obj[key]).__name__}, not a JSON {_JSON_NAMES.get(kind, kind)}"
            )


def refuse_nonfinite(path: str | os.PathLike, groups: dict) -> None:
    """Refuse (ArtifactError) weights with NaN or infinite entries: `groups` maps a name (e.g. "critic")
    to its tensors (a state dict, or one tensor); the message counts them per group, e.g.
    "<file>: 4034 non-finite values in critic.*"."""
    import torch

    counts = {}
    for name, tensors in groups.items():
        items = tensors.values() if isinstance(tensors, dict) else [tensors]
        floats = [t for t in items if isinstance(t, torch.Tensor) and t.is_floating_point()]
        counts[name] = sum(int((~torch.isfinite(t)).sum()) for t in floats)
    bad = [f"{n} non-finite values in {name}.*" for name, n in counts.items() if n]
    if bad:
        raise ArtifactError(f"{path}: {', '.join(bad)}")


def atomic_torch_save(obj, path: str | os.PathLike) -> None:
    """`torch.save` atomically, byte-for-byte reproducible: saved as `archive.pt` in a temporary folder
    beside `path` (the zip's entries take the file's name), then renamed over `path`."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}"))
    try:
        staged = folder / "archive.pt"
        torch.save(obj, staged)
        os.chmod(staged, 0o644)
        _fsync(staged)
        os.replace(staged, path)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    _fsync(path.parent, directory=True)


def save_figure(fig, path: str | os.PathLike, dpi: int = 120) -> None:
    """Save a matplotlib figure atomically (the format follows the path's suffix) and close it."""
    import matplotlib.pyplot as plt

    try:
        _atomic(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format=Path(path).suffix.lstrip(".") or "png"))
    finally:
        plt.close(fig)


def git_commit() -> str:
    """The checkout's HEAD, recorded beside every artefact ("unknown" outside a git checkout)."""
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).resolve().parent,
        ).stdout.strip()
    except Exception:
        return "unknown"
