"""Where the shipped artefacts live: the one place that names the checkpoint folders.

The root is, in this order: the folder named by the environment variable `SLIDE_CHECKPOINTS`;
`paper_results/checkpoints` under the working directory when it exists (a repository checkout, so
`--overwrite-shipped` writes land in the repository); the copy installed with the package (the
default scene's policies and predictors, as the package `slide_checkpoints`, found with
`importlib.resources`). Read at call time, so a test or a user can point the toolkit elsewhere
without editing code.
"""

from __future__ import annotations

import importlib.resources
import os
from pathlib import Path

__all__ = [
    "ENV_VAR",
    "DEFAULT_ROOT",
    "PACKAGE",
    "checkpoints_root",
    "installed_root",
    "policy_dir",
    "predictors_dir",
    "predictor_path",
    "where",
    "inside_shipped",
]

ENV_VAR = "SLIDE_CHECKPOINTS"
DEFAULT_ROOT = Path("paper_results/checkpoints")
PACKAGE = "slide_checkpoints"  # the wheel's copy of DEFAULT_ROOT's default-scene folders


def installed_root() -> Path | None:
    """The checkpoints installed as package data, or None where the package is not installed (or
    not on a file system, e.g. inside a zip: the loaders need real paths)."""
    try:
        root = importlib.resources.files(PACKAGE)
    except ModuleNotFoundError:
        return None
    return root if isinstance(root, Path) and root.is_dir() else None


def checkpoints_root() -> Path:
    """The shipped checkpoints' folder: $SLIDE_CHECKPOINTS, else ./paper_results/checkpoints if it
    exists, else the installed package data; DEFAULT_ROOT (for the error messages) where none is."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env)
    if DEFAULT_ROOT.is_dir():
        return DEFAULT_ROOT
    return installed_root() or DEFAULT_ROOT


def policy_dir(method: str) -> Path:
    """The shipped export of a learned method (robust-ra, marginal-ra, slide)."""
    return checkpoints_root() / method


def predictors_dir() -> Path:
    """The shipped behaviour predictors (marginal.pt, cbp.pt and their meta files)."""
    return checkpoints_root() / "predictors"


def predictor_path(kind: str) -> Path:
    """The shipped predictor of `kind` ('marginal' or 'cbp')."""
    return predictors_dir() / f"{kind}.pt"


def where(path: str | os.PathLike) -> str:
    """A path as an error message should show it: as given, and absolute when it is relative, with
    how to point the toolkit elsewhere (users run from outside the repository root)."""
    p = Path(path)
    shown = str(p) if p.is_absolute() else f"{p} (resolved from {Path.cwd()} to {p.resolve()})"
    return (
        f"{shown}; run from the repository root, set {ENV_VAR} to the checkpoints folder, or install "
        f"the package (its wheel carries the default scene's checkpoints)"
    )


def inside_shipped(path: str | os.PathLike) -> bool:
    """Whether `path` lies in the shipped checkpoints' folder, which no command writes into unless
    the user says so explicitly (`--overwrite-shipped`)."""
    root = checkpoints_root().resolve()
    p = Path(path).resolve()
    return p == root or root in p.parents
