"""Closed-loop tables: run methods on paired trials, write JSON, Markdown and the time histogram."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import cast

import numpy as np

from comparisons.evaluate import Outcomes, Trials, run_closed_loop, summarise_outcomes
from comparisons.methods import DISPLAY, build, parse_methods
from comparisons.parallel import RunJob, run_jobs
from comparisons.reports.paper_numbers import TABLE1
from slide.io import atomic_write_json, save_figure, undefined_as_null
from slide.scene import Scene


def evaluate_methods(
    methods: str | list[str],
    human: str,
    trials: int,
    seed: int,
    scene: Scene | None = None,
    progress: bool | None = None,
    policy_dirs: dict[str, str] | None = None,
    workers: int | None = 1,
) -> tuple[dict, dict[str, Outcomes]]:
    """Run each method on the same trials; return the results JSON object and per-trial outcomes.
    `policy_dirs` maps a learned method to a checkpoint directory other than the shipped one;
    `workers` processes run the methods at once (None: every core), with the same results as one."""
    policy_dirs = policy_dirs or {}
    scene = scene or Scene()
    names = parse_methods(methods)
    if workers == 1 or len(names) == 1:
        batch = Trials.sample(scene, trials, seed)
        # every controller (and checkpoint) is loaded before any runs: a bad checkpoint fails at once
        controllers = {name: build(name, scene, policy_dirs.get(name)) for name in names}
        outcomes = {
            name: run_closed_loop(scene, controllers[name], human, batch, progress=progress, desc=name)
            for name in names
        }
    else:
        jobs = {name: RunJob(name, human, trials, seed, policy_dir=policy_dirs.get(name)) for name in names}
        done = run_jobs(list(jobs.values()), scene.config, workers, progress)
        outcomes = {name: done[job] for name, job in jobs.items()}
    rows = {name: summarise_outcomes(out, scene.config.dt) for name, out in outcomes.items()}
    results = {
        "human": human,
        "trials": int(trials),
        "seed": int(seed),
        "methods": rows,
        "scene_config": scene.config.to_dict(),
    }
    if policy_dirs:
        results["policy_dirs"] = dict(policy_dirs)
    return results, outcomes


def _pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def _bracket(iv: dict | None, key: str, scale: float, digits: int) -> str:
    """ " [lo, hi]" of one interval cell (`comparisons.reports.intervals`), or nothing without intervals."""
    if iv is None:
        return ""
    lo, hi = iv[key]["lo"], iv[key]["hi"]
    return f" [{scale * lo:.{digits}f}, {scale * hi:.{digits}f}]"


def markdown_table(results: dict, paper: dict | None = TABLE1, intervals: dict | None = None) -> str:
    """Our rows (percentages, mean ± std seconds) beside the paper's where it reports the method;
    with `intervals` (method -> `comparisons.reports.intervals.outcome_intervals`), each rate and mean time
    is followed by its 95% interval in brackets."""
    head = "| Method | Collision | Completion | Timeout | Completion time (s) |"
    if paper:
        head += " Paper: collision / completion / time |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, r in results["methods"].items():
        iv = None if intervals is None else intervals[name]
        rates = [
            f"{_pct(r[k])}{_bracket(iv, k, 100, 1)}" for k in ("collision_rate", "completion_rate", "timeout_rate")
        ]
        t = f"{r['completion_time_mean']:.2f} ± {r['completion_time_std']:.2f}"
        t += _bracket(iv, "completion_time_mean", 1, 2)
        row = f"| {DISPLAY.get(name, name)} | {' | '.join(rates)} | {t} |"
        if paper:
            p = paper.get(name)
            row += f" {p[0]}% / {p[1]}% / {p[2]} ± {p[3]} |" if p else " — |"
        lines.append(row)
    return "\n".join(lines) + "\n"


def print_table(results: dict, intervals: dict | None = None) -> None:
    print(f"human: {results['human']}, trials: {results['trials']}, seed: {results['seed']}")
    if intervals is not None:
        print("[lo, hi]: 95% intervals (rates: Wilson score; mean time: percentile bootstrap)")
    # the paper's Table I is for the influenceable human only
    print(markdown_table(results, TABLE1 if results["human"] == "influenceable" else None, intervals))


def save_histogram(outcomes: dict[str, Outcomes], dt: float, path: str | os.PathLike, title: str = "") -> None:
    """Completion-time histogram of every method (paper Fig. 3); timeouts in the last bin."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    bins = np.arange(0, 15.5 + 1e-9, 0.5)
    for name, out in outcomes.items():
        t = np.where(out.completion, out.end_step * dt, 15.25)
        t = t[~out.collision]
        ax.hist(t, bins=cast("Sequence[float]", bins), histtype="step", linewidth=1.5, label=DISPLAY.get(name, name))
    ax.set_xlabel("completion time (s); last bin: timeout")
    ax.set_ylabel("trials")
    ax.set_title(title or "Closed-loop completion times")
    ax.legend()
    fig.tight_layout()
    save_figure(fig, path)


def write_results(results: dict, path: str | os.PathLike) -> None:
    """The results as strict JSON, an undefined statistic (NaN: e.g. no completed trial) as null."""
    atomic_write_json(path, undefined_as_null(results), sort_keys=True)
