"""A sweep folder's files: the manifest (the request, and per task its status, command, commit, config
and wall time), each training run's folder, and each task's log and started marker.

Written by the sweep (`comparisons.orchestration.sweep`), read by its report and its progress line."""

from __future__ import annotations

from pathlib import Path

from slide.io import ArtifactError, atomic_write_json, read_json, require_keys

__all__ = ["MANIFEST", "SCHEMA", "task_file", "run_folder", "read_manifest", "write_manifest"]

MANIFEST = "manifest.json"
SCHEMA = 1


def task_file(out: Path, task_id: str, suffix: str) -> Path:
    """Where the sweep keeps a task's log and started marker: OUT/tasks/<id with / as __><suffix>."""
    return out / "tasks" / (task_id.replace("/", "__") + suffix)


def run_folder(out: Path, scene: str, method: str, seed: int) -> Path:
    """One training run's folder in a sweep: run/ (checkpoint, log), export/, eval-sE.json."""
    return out / "runs" / scene / f"{method}-s{seed}"


def read_manifest(path: Path) -> dict:
    """A sweep's manifest; unusable content (empty, not JSON, a part missing or of the wrong type) is
    an ArtifactError naming the file."""
    how = "move it away to start the sweep again"
    try:
        man = read_json(path, "sweep manifest")
        require_keys(man, path, ["request", "runs", "progress"], "sweep manifest")
        require_keys(man, path, ["sessions"], "sweep manifest", list)
    except ArtifactError as e:
        raise ArtifactError(f"{e}; {how}") from None
    return man


def write_manifest(out: Path, man: dict) -> None:
    """The manifest, atomically (a reader or a killed sweep never sees half of it)."""
    atomic_write_json(out / MANIFEST, man, sort_keys=True)
