"""`slide bench`: per-item costs and throughputs, written to paper_results/benchmarks.md.

Benchmarks report rates and per-item costs (medians over repeats), never pass/fail; the wall times
of whole evaluations are measured end to end. Each section is a function returning table rows.
"""
from __future__ import annotations

import platform
import statistics
import time
from datetime import datetime, timezone
from typing import Callable

import torch

from slide.nominal import NominalController
from slide.scene import Scene

from .tables import atomic_write_text


def _median_time(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up (CasADi maps are built on first call)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def bench_simulator(quick: bool) -> list[tuple[str, str]]:
    scene = Scene()
    rows = []
    for n in (1, 256, 4096):
        x = scene.sample_initial_states(n, torch.Generator().manual_seed(0))
        u = torch.zeros(n, 2, dtype=torch.float64)
        dt = _median_time(lambda: scene.step(x, u, u), 3 if quick else 20)
        rows.append((f"scene step, {n} envs (both arms, {scene.config.substeps} RK4 substeps)",
                     f"{n / dt:,.0f} env-steps/s ({dt * 1e3:.2f} ms/step)"))
    return rows


def bench_nominal(quick: bool) -> list[tuple[str, str]]:
    scene = Scene()
    ctrl = NominalController(scene)
    rows = []
    for n in (1, 1000):
        x = scene.sample_initial_states(n, torch.Generator().manual_seed(0)).numpy()
        dt = _median_time(lambda: ctrl(x), 5 if quick else 50)
        rows.append((f"NoSafety controller, batch {n} (mapped CasADi Function)",
                     f"{dt / n * 1e6:.2f} µs/item ({dt * 1e3:.3f} ms/call)"))
    return rows


def bench_evaluation(quick: bool) -> list[tuple[str, str]]:
    from .tables import evaluate_methods

    trials = 100 if quick else 1000
    t = time.perf_counter()
    evaluate_methods("nosafety", "influenceable", trials, 0, progress=False)
    wall = time.perf_counter() - t
    return [(f"`slide evaluate --methods nosafety --trials {trials}` (influenceable)", f"{wall:.1f} s wall")]


SECTIONS: list[tuple[str, Callable[[bool], list[tuple[str, str]]]]] = [
    ("Simulator", bench_simulator),
    ("Nominal controller", bench_nominal),
    ("Closed-loop evaluation", bench_evaluation),
]


def run_benchmarks(out: str | None = "paper_results/benchmarks.md", quick: bool = False) -> str:
    """Run every section and write the Markdown report; return its text."""
    lines = ["# Benchmarks", "",
             f"Produced by `slide bench` on {datetime.now(timezone.utc):%Y-%m-%d} "
             f"({platform.processor() or platform.machine()}, torch threads {torch.get_num_threads()}"
             f"{', quick sizes' if quick else ''}).", ""]
    for title, fn in SECTIONS:
        lines += [f"## {title}", "", "| what | measured |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in fn(quick)]
        lines.append("")
    text = "\n".join(lines)
    if out:
        atomic_write_text(out, text)
    return text
