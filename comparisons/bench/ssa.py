"""Benchmark of the SSA filter inside the closed loop: per-step filter cost and intervention share.

`benchmark_ssa(batch=1000, steps=150)` runs the nominal controller wrapped in the SSA filter against
a batch of influenceable humans through the shared evaluator (the episode cut to `steps` control
periods) and times every `filter` call. The trials are the seed's paired trials of `slide evaluate`.
Variants: "exact" (the default QP solver, batched active-set enumeration), "per_item" and "block"
(the OSQP back end in that layout).
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np
import torch

from comparisons.evaluate import Trials, run_closed_loop
from safefilters.interface import Filtered
from safefilters.ssa import SSAConfig, SSAFilter
from slide.nominal import NominalController
from slide.scene import Scene

VARIANTS: dict[str, dict[str, Any]] = {
    "exact": dict(solver="exact"),
    "per_item": dict(solver="osqp", layout="per_item"),
    "block": dict(solver="osqp", layout="block"),
}


def benchmark_ssa(
    batch: int = 1000,
    steps: int = 150,
    seed: int = 0,
    human: str = "influenceable",
    layouts: tuple[str, ...] = ("exact", "per_item"),
    config: SSAConfig | None = None,
) -> dict:
    """Median per-step filter cost (ms, µs per item) and the share of steps where it intervenes.

    One closed loop per variant in `layouts` (names of `VARIANTS`); they solve the same QPs, but
    where OSQP fails to converge its emergency action changes the loop. Shares count only steps of
    trials still running.
    """
    unknown = set(layouts) - set(VARIANTS)
    if unknown:
        raise ValueError(f"unknown SSA benchmark variants {sorted(unknown)}; known: {sorted(VARIANTS)}")
    if steps <= 0 or batch <= 0:
        raise ValueError(f"batch and steps must be positive, got {batch}, {steps}")
    base = Scene()
    scene = Scene(replace(base.config, episode_time=steps * base.config.dt))
    trials = Trials.sample(scene, batch, seed)
    config = config or SSAConfig(index_backend="torch")  # as the scene's `ssa` method runs it
    out: dict = {
        "batch": batch,
        "steps": steps,
        "seed": seed,
        "human": human,
        "config": {"d_min": config.d_min, "k": config.k, "eta": config.eta},
    }
    for layout in layouts:
        out[layout] = _run_variant(scene, trials, human, replace(config, **VARIANTS[layout]), batch)
    return out


def _run_variant(scene: Scene, trials: Trials, human: str, config: SSAConfig, batch: int) -> dict:
    """One closed loop of the nominal controller in the SSA filter of `config` on the `batch` trials: its
    per-step cost, the index's cost on the start states, and what the filter did."""
    c = scene.config
    ssa = SSAFilter(c.robot, c.human, config)
    controller = _Recording(NominalController(scene), ssa)
    t0 = time.perf_counter()
    result = run_closed_loop(scene, controller, human, trials, progress=False)
    assert result.interventions is not None  # run_closed_loop counts them
    wall = time.perf_counter() - t0
    t = np.asarray(ssa.timings)
    running = np.concatenate(controller.running)
    qp = np.concatenate(controller.qp_items)
    x0 = trials.states.numpy()
    index_times = []
    for _ in range(5):
        t1 = time.perf_counter()
        ssa.constraints(x0)
        index_times.append(time.perf_counter() - t1)
    return {
        "median_step_ms": float(np.median(t) * 1e3),
        "p90_step_ms": float(np.percentile(t, 90) * 1e3),
        "median_us_per_item": float(np.median(t) / batch * 1e6),
        "index_ms": float(np.median(index_times) * 1e3),  # φ, L_f φ, L_g φ of the whole batch
        "qp_items_per_step": float(qp.sum() / max(len(t), 1)),  # items that needed the QP (finished ones too)
        "total_filter_s": float(t.sum()),
        "loop_wall_s": wall,
        "intervention_share": float(result.interventions.sum() / result.end_step.sum()),
        "qp_share": float(qp[running].mean()),  # running steps that needed the QP
        "relaxed_share": float(np.concatenate(controller.relaxed)[running].mean()),
        "failed_steps": int(np.concatenate(controller.failed)[running].sum()),
        "collision_rate": float(result.collision.mean()),
        "completion_rate": float(result.completion.mean()),
    }


class _Recording(Filtered):
    """Filtered, also keeping per step which items were still running and what the filter did."""

    def __init__(self, nominal, safety_filter):
        super().__init__(nominal, safety_filter)
        self.running, self.qp_items, self.relaxed, self.failed = [], [], [], []
        self._done = None

    def __call__(self, state):
        action = super().__call__(state)
        r = self.last_report
        status = r.solver_status
        self.qp_items.append(~np.isin(status, ["passthrough", "clipped"]))  # a bare box clip needs no QP
        self.relaxed.append(status == "relaxed")
        self.failed.append(status == "failed")
        # a finished trial's state is frozen; it is "running" until the evaluator stops stepping it
        scene = self.nominal.scene
        x = torch.as_tensor(state)
        ended = (scene.failure_margin(x) > 0) | (scene.target_margin(x) <= 0)
        self.running.append(~ended.numpy())
        return action


def format_benchmark(result: dict) -> str:
    lines = [
        f"SSA filter, batch {result['batch']}, {result['steps']} steps, {result['human']} human, "
        f"seed {result['seed']}, config {result['config']}"
    ]
    for layout in VARIANTS:
        r = result.get(layout)
        if r:
            lines.append(
                f"  {layout:8s}: median {r['median_step_ms']:.1f} ms/step "
                f"({r['median_us_per_item']:.1f} µs/item), "
                f"p90 {r['p90_step_ms']:.1f} ms, index {r['index_ms']:.1f} ms, "
                f"{r['qp_items_per_step']:.0f} QPs/step, filter total {r['total_filter_s']:.1f} s of "
                f"{r['loop_wall_s']:.1f} s; intervenes on {100 * r['intervention_share']:.1f}% of steps, "
                f"QP on {100 * r['qp_share']:.1f}%, relaxed {100 * r['relaxed_share']:.2f}%, "
                f"failed {r['failed_steps']}"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    import sys

    torch.set_num_threads(1)  # small tensors: a second intra-op thread only adds waiting on a shared machine
    batch = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 150
    print(format_benchmark(benchmark_ssa(batch, steps, layouts=tuple(VARIANTS))))
