"""`slide reproduce`: regenerate the paper's tables and figures into paper_results/.

Every number is recomputed here from the shipped checkpoints; each artefact records the command,
seed and commit that produced it. Methods whose checkpoints are not shipped yet are left out of
the tables, and the report says which and how to train them.
"""
from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

from slide.scene import Scene

from .methods import METHODS
from .tables import atomic_write_text, evaluate_methods, markdown_table, save_histogram, write_results

TABLE1_METHODS = ["nosafety", "ssa", "robust-ra", "marginal-ra", "slide", "slide-filter"]


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def table1(out: Path, trials: int, seed: int) -> None:
    """Table I (all available methods, influenceable human) and Fig. 3 (completion-time histogram)."""
    scene = Scene()
    methods = [m for m in TABLE1_METHODS if m in METHODS]
    missing = [m for m in TABLE1_METHODS if m not in METHODS]
    results, outcomes = evaluate_methods(methods, "influenceable", trials, seed, scene)
    write_results(results, out / "table1_closed_loop.json")
    command = f"slide reproduce --trials {trials} --seed {seed}"
    md = ["# Table I: closed-loop results, influenceable human", "",
          f"{trials} paired trials, seed {seed}. Ours beside the paper's.", "",
          markdown_table(results),
          f"Produced by `{command}` at commit `{git_commit()}`.", ""]
    if missing:
        md.append(f"Not in this table yet (not implemented in this checkout): {', '.join(missing)}.")
    atomic_write_text(out / "table1_closed_loop.md", "\n".join(md) + "\n")
    save_histogram(outcomes, scene.config.dt, out / "fig3_completion_times.png",
                   f"Completion times, influenceable human, {trials} trials")


def reproduce(out_dir: str = "paper_results", trials: int = 1000, seed: int = 0) -> None:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    table1(out, trials, seed)
    print((out / "table1_closed_loop.md").read_text())
    atomic_write_text(out / "reproduce_meta.json", json.dumps(
        {"command": f"slide reproduce --trials {trials} --seed {seed}", "commit": git_commit(),
         "seed": seed, "trials": trials, "wall_time_s": round(time.perf_counter() - t, 1)}, indent=2) + "\n")
    print(f"reproduce: wrote {out}/ in {time.perf_counter() - t:.1f} s")
