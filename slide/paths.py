"""Where the shipped artefacts live: the one place that names the checkpoint folders.

The root is `paper_results/checkpoints` under the working directory (the repository root, where
`slide` is meant to be run), or the folder named by the environment variable `SLIDE_CHECKPOINTS`.
Read at call time, so a test or a user can point the toolkit elsewhere without editing code.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "SLIDE_CHECKPOINTS"
DEFAULT_ROOT = Path("paper_results/checkpoints")


def checkpoints_root() -> Path:
    """The shipped checkpoints' folder: $SLIDE_CHECKPOINTS, else paper_results/checkpoints."""
    env = os.environ.get(ENV_VAR)
    return Path(env) if env else DEFAULT_ROOT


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
    return f"{shown}; run from the repository root or set {ENV_VAR} to the checkpoints folder"


def inside_shipped(path: str | os.PathLike) -> bool:
    """Whether `path` lies in the shipped checkpoints' folder, which no command writes into unless
    the user says so explicitly (`--overwrite-shipped`)."""
    root = checkpoints_root().resolve()
    p = Path(path).resolve()
    return p == root or root in p.parents
