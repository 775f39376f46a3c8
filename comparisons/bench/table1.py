"""Table I's closed loops timed: its methods on paired trials against the influenceable human, run on
every core (`comparisons.parallel.run_jobs`: this process and spawned workers) beside one process
running them one after another, in the same `slide bench` run.

Wall seconds and CPU seconds (this process's and its workers', which `run_jobs` has reaped by the time
it returns) are reported for both, the one-process run per method too, and whether the two runs'
rows are byte for byte the same JSON (they must be: a run's numbers do not depend on where it ran).
"""

from __future__ import annotations

import resource
import time
from collections.abc import Callable
from typing import TypeVar

from comparisons.evaluate import Trials, run_closed_loop, summarise_outcomes
from comparisons.methods import DISPLAY, build, missing_artifact
from comparisons.parallel import default_workers
from comparisons.reports.tables import evaluate_methods
from slide.io import to_json, undefined_as_null
from slide.scene import Scene

__all__ = ["TABLE1_TIMED", "bench_table1", "one_process", "timed"]

# The paper's Table I rows (NoSafety, its SSA, Robust-RA, Marginal-RA, SLIDE) with the tuned SSA and
# the SLIDE value filter: the seven closed loops whose cost the table's computation is measured by
TABLE1_TIMED = ("nosafety", "ssa-paper", "ssa", "robust-ra", "marginal-ra", "slide", "slide-filter")
HUMAN, SEED = "influenceable", 0

T = TypeVar("T")


def _cpu_seconds() -> float:
    """User and system CPU seconds of this process and of its reaped child processes."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def timed(fn: Callable[[], T]) -> tuple[T, float, float]:
    """(fn(), wall seconds, CPU seconds of this process and the children it reaped meanwhile)."""
    wall, cpu = time.perf_counter(), _cpu_seconds()
    out = fn()
    return out, time.perf_counter() - wall, _cpu_seconds() - cpu


def one_process(methods: list[str], trials: int) -> tuple[dict, dict[str, float]]:
    """Each method's results row, run here one after another on the same trials, and its CPU seconds."""
    scene = Scene()
    batch = Trials.sample(scene, trials, SEED)
    rows, cpu = {}, {}
    for method in methods:
        t = time.process_time()
        out = run_closed_loop(scene, build(method, scene), HUMAN, batch, progress=False)
        rows[method] = summarise_outcomes(out, scene.config.dt)
        cpu[method] = time.process_time() - t
    return rows, cpu


def _as_json(rows: dict) -> str:
    """The rows as the results file holds them (to compare two runs' bytes)."""
    return to_json(undefined_as_null(rows), "Table I's rows", sort_keys=True)


def bench_table1(quick: bool) -> list[tuple[str, str]]:
    """Rows: Table I's closed loops in one process (per method, and in all) and on every core."""
    methods = [m for m in TABLE1_TIMED if not missing_artifact(m)]
    if not methods:
        return [("Table I", "no method can run (checkpoints missing)")]
    trials, workers = (100 if quick else 1000), default_workers()
    (alone, per_method), wall_1, cpu_1 = timed(lambda: one_process(methods, trials))
    (results, _), wall_n, cpu_n = timed(
        lambda: evaluate_methods(methods, HUMAN, trials, SEED, progress=False, workers=workers)
    )
    same = _as_json(alone) == _as_json(results["methods"])
    what = f"Table I's {len(methods)} closed loops, {trials} trials each ({HUMAN} human, seed {SEED})"
    parts = ", ".join(f"{DISPLAY.get(m, m)} {s:.1f}" for m, s in sorted(per_method.items(), key=lambda kv: -kv[1]))
    return [
        (f"{what}: one process, one after another", f"{wall_1:.1f} s wall, {cpu_1:.1f} s CPU ({parts})"),
        (
            f"{what}: on {workers} processes (`--workers {workers}`: this one and {workers - 1} spawned)",
            f"{wall_n:.1f} s wall ({wall_1 / wall_n:.2f}x faster), {cpu_n:.1f} s CPU with the workers' start-up; "
            f"rows byte-identical to one process: {'yes' if same else 'NO'}",
        ),
    ]
