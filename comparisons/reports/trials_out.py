"""Per-trial results for analysis elsewhere (`slide evaluate --trials-out FILE`): one row per trial
and method, CSV always, Parquet where pandas and pyarrow are installed.

Columns: the method, the seed and trial index (with the seed, the trial's start and human noise
are reproducible), the start state (robot then human joint angles and speeds), the human's initial
goal and kind, the outcome (collision, completion, timeout: exactly one is true), the completion
time in seconds (empty where the trial did not complete), the time the trial ended, and the number
of steps where a filter intervened, where a fallback produced the action, and the human's goal
changes. Summing a column over a method's rows gives the rates `slide evaluate` prints.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

import numpy as np

from comparisons.evaluate import Outcomes, Trials
from slide.io import atomic_write_bytes, atomic_write_text

__all__ = ["STATE_COLUMNS", "COLUMNS", "SUFFIXES", "check_trials_out", "trial_columns", "write_trials"]

STATE_COLUMNS = ("robot_q1", "robot_q2", "robot_dq1", "robot_dq2", "human_q1", "human_q2", "human_dq1", "human_dq2")
COLUMNS = (
    ("method", "seed", "trial")
    + STATE_COLUMNS
    + ("human_goal", "human", "collision", "completion", "timeout", "completion_time_s", "end_time_s")
    + ("interventions", "fallbacks", "human_switches")
)
SUFFIXES = (".csv", ".parquet")


def check_trials_out(path: str | None, flag: str = "--trials-out") -> None:
    """Refuse, before any work, a path that is neither .csv nor .parquet, or .parquet without pandas
    and pyarrow."""
    if path is None:
        return
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"{flag} {path}: give a .csv or .parquet path")
    if suffix == ".parquet":
        try:
            import pandas  # noqa: F401
            import pyarrow  # noqa: F401
        except ImportError:
            raise ValueError(
                f"{flag} {path}: Parquet needs pandas and pyarrow (pip install pandas pyarrow); or give a .csv path"
            ) from None


def _counts(a: np.ndarray | None, n: int) -> np.ndarray:
    """A per-trial count, or -1 where the method does not report it."""
    return np.full(n, -1, dtype=np.int64) if a is None else np.asarray(a, dtype=np.int64)


def trial_columns(batch: Trials, outcomes: dict[str, Outcomes], human: str, dt: float) -> dict[str, np.ndarray]:
    """The table as columns (each of length methods x trials, method-major, trials in index order)."""
    n, m = batch.states.shape[0], len(outcomes)
    outs = list(outcomes.values())
    states = np.tile(batch.states.numpy().astype(float), (m, 1))
    cat = lambda field: np.concatenate([np.asarray(getattr(o, field)) for o in outs])  # noqa: E731
    collision, completion = cat("collision").astype(bool), cat("completion").astype(bool)
    end = cat("end_step") * dt
    cols = {
        "method": np.repeat(np.array(list(outcomes), dtype=object), n),
        "seed": np.full(n * m, batch.seed, dtype=np.int64),
        "trial": np.tile(np.arange(n, dtype=np.int64), m),
    }
    cols |= {name: states[:, i] for i, name in enumerate(STATE_COLUMNS)}
    cols |= {
        "human_goal": np.tile(batch.human_goals.numpy().astype(np.int64), m),
        "human": np.full(n * m, human, dtype=object),
        "collision": collision,
        "completion": completion,
        "timeout": ~collision & ~completion,
        "completion_time_s": np.where(completion, end, np.nan),
        "end_time_s": end,
        "interventions": np.concatenate([_counts(o.interventions, n) for o in outs]),
        "fallbacks": np.concatenate([_counts(o.fallbacks, n) for o in outs]),
        "human_switches": cat("human_switches").astype(np.int64),
    }
    return cols


def _text(column: np.ndarray) -> np.ndarray:
    """A column as CSV cells: booleans True/False, floats at full precision, NaN as an empty cell."""
    if column.dtype == bool:
        return np.where(column, "True", "False")
    if np.issubdtype(column.dtype, np.floating):
        return np.where(np.isnan(column), "", column.astype(str))
    return column.astype(str)


def write_trials(path: str | os.PathLike, columns: dict[str, np.ndarray]) -> None:
    """Write the columns to `path` (.csv, or .parquet with pandas and pyarrow), atomically."""
    path = Path(path)
    if path.suffix.lower() == ".parquet":
        import pandas as pd

        data = io.BytesIO()
        pd.DataFrame(columns).to_parquet(data, index=False)
        atomic_write_bytes(path, data.getvalue())
        return
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(list(columns))
    writer.writerows(zip(*(_text(c).tolist() for c in columns.values())))
    atomic_write_text(path, text.getvalue())
