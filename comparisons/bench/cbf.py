"""Benchmark of the CBF-QP and HOCBF filters: per-item cost on the arm scene beside the SSA, and on a
2-D point mass beside cbfpy (a JAX CBF library) where it is importable.

`bench_cbf(quick)` returns table rows like the other `slide bench` sections:

- arm scene: the methods `ssa`, `cbf` and `hocbf` (nominal controller behind each filter) in the
  closed loop against influenceable humans, the same trials for all three, the episode cut to a
  number of control periods; the share of steps each intervened, and its filter's CPU time per
  call on states its loop visited;
- point mass: ṗ = v, v̇ = u, |u_i| <= 1, one disc, HOCBF h = ‖p − o‖ − r with α₁ = α₂ = 1, on the same
  random states for both; ours at batch 1000 (per item) and 1, cbfpy's exact (hard-constrained
  qpax) QP jitted and vmapped at batch 1000 (per item) and jitted for one state, with the largest
  difference between the two answers. Times are CPU times (medians), robust to a shared machine.
"""

from __future__ import annotations

import os
import statistics
import time
import warnings
from collections.abc import Callable
from dataclasses import replace
from typing import Any, cast

import numpy as np

from safefilters.cbf import HOCBFConfig, HOCBFFilter
from safefilters.interface import STATUS_RELAXED
from safefilters.systems import DoubleIntegrator

__all__ = ["bench_cbf", "point_mass_problem"]

OBSTACLE, RADIUS, GAINS = (1.0, 0.1), 0.4, (1.0, 1.0)  # the point-mass problem: disc centre, radius, (α₁, α₂)


def _median(fn: Callable[[], object], repeats: int) -> float:
    """Median CPU seconds of one call (CPU time: the machine may be shared), after a warm-up call
    (CasADi maps and jax traces are built on the first)."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.process_time()
        fn()
        times.append(time.process_time() - t)
    return statistics.median(times)


def arm_rows(batch: int, steps: int, every: int = 10) -> list[tuple[str, str]]:
    """The SSA, CBF-QP and HOCBF in the arm's closed loop on the same trials: each one's intervention
    share, and its filter's median CPU time per call on the states its own loop visited (every
    `every`-th step), the three timed interleaved, call by call."""
    from comparisons.evaluate import Trials, run_closed_loop
    from comparisons.methods import DISPLAY, build
    from slide.scene import Scene

    base = Scene()
    scene = Scene(replace(base.config, episode_time=steps * base.config.dt))
    trials = Trials.sample(scene, batch, 0)
    names = ("ssa", "cbf", "hocbf")
    loops: dict[str, tuple[Any, list[np.ndarray], float]] = {}  # name -> (controller, states visited, share)
    for name in names:
        controller = build(name, scene)
        visited: list[np.ndarray] = []

        def keep(k, x, *_, visited=visited):
            if k % every == 0:
                visited.append(x.numpy().copy())

        result = run_closed_loop(scene, controller, "influenceable", trials, progress=False, on_step=keep)
        assert result.interventions is not None  # run_closed_loop counts them
        loops[name] = (controller, visited, result.interventions.sum() / result.end_step.sum())
    times: dict[str, list[float]] = {name: [] for name in names}
    for j in range(min(len(v) for _, v, _ in loops.values())):
        for name in names:
            controller, visited, _ = loops[name]
            x = visited[j]
            u = controller.nominal(x)
            call = cast("Callable[[], object]", lambda c=controller, x=x, u=u: c.safety_filter.filter(x, u))
            times[name].append(_median(call, 3))
    rows = []
    for name in names:
        t = statistics.median(times[name])
        rows.append(
            (
                f"{DISPLAY[name]} filter, arm scene, batch {batch}, states of its {steps}-step loop (exact 2-D QP)",
                f"median {t * 1e3:.1f} ms CPU/call ({t / batch * 1e6:.1f} µs/item); "
                f"intervenes on {100 * loops[name][2]:.1f}% of steps",
            )
        )
    return rows


def point_mass_problem(n: int, seed: int = 0) -> tuple[DoubleIntegrator, np.ndarray, np.ndarray]:
    """The point mass with one still disc, n random states (B, 8) and nominal accelerations (B, 2)."""
    rng = np.random.default_rng(seed)
    system = DoubleIntegrator(radii=(RADIUS,), accel_limit=(1.0, 1.0))
    robot = np.column_stack([rng.uniform(-0.5, 2.5, (n, 2)), rng.normal(0.0, 0.5, (n, 2))])
    x = system.state(robot, np.tile(OBSTACLE, (n, 1, 1)), np.zeros((n, 1, 2)))
    return system, x, rng.normal(0.0, 1.0, (n, 2))


def point_mass_rows(quick: bool) -> list[tuple[str, str]]:
    system, x, u = point_mass_problem(1000)
    f = HOCBFFilter(
        system.distance_barrier(), system.action_low, system.action_high, HOCBFConfig(alpha1=GAINS[0], alpha2=GAINS[1])
    )
    repeats = 5 if quick else 30
    ours = _median(lambda: f.filter(x, u), repeats)
    one = _median(lambda: f.filter(x[:1], u[:1]), repeats * 10)
    rows = [
        (
            "HOCBF, point mass and a disc, batch 1000 (this toolkit, exact 2-D QP)",
            f"{ours / 1000 * 1e6:.2f} µs/item ({ours * 1e3:.2f} ms/call)",
        ),
        ("HOCBF, point mass and a disc, one state (this toolkit)", f"{one * 1e6:.0f} µs/call"),
    ]
    action, report = f.filter(x, u)
    return rows + _cbfpy_rows(x, u, action, report.solver_status == STATUS_RELAXED, repeats)


def _cbfpy_rows(x, u, ours: np.ndarray, infeasible: np.ndarray, repeats: int) -> list[tuple[str, str]]:
    """cbfpy on the same problem, or a row saying why it was not measured. Its hard QP has no answer
    where the problem is infeasible (ours relaxes it there), so the answers are compared elsewhere."""
    flags = (("JAX_ENABLE_X64", "True"), ("JAX_PLATFORMS", "cpu"), ("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false"))
    for key, value in flags:  # one thread, float64, as ours
        os.environ.setdefault(key, value)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # cbfpy's advice on BLAS threads (numpy's BLAS is loaded already)
            import jax
            import jax.numpy as jnp
            from cbfpy import CBF, CBFConfig
    except ImportError as e:
        return [("cbfpy (JAX) on the same problem", f"not measured: cbfpy is not importable ({e})")]
    jax.config.update("jax_enable_x64", True)

    class PointMass(CBFConfig):
        def __init__(self):
            super().__init__(n=4, m=2, u_min=-jnp.ones(2), u_max=jnp.ones(2), relax_qp=False, solver_tol=1e-10)

        def f(self, z):
            return jnp.array([z[2], z[3], 0.0, 0.0])

        def g(self, z):
            return jnp.vstack([jnp.zeros((2, 2)), jnp.eye(2)])

        def h_2(self, z):
            return jnp.array([jnp.linalg.norm(z[:2] - jnp.asarray(OBSTACLE)) - RADIUS])

        def alpha(self, h):
            return GAINS[1] * h

        def alpha_2(self, h):
            return GAINS[0] * h

    cbf = CBF.from_config(PointMass())
    batched = jax.jit(jax.vmap(cbf.safety_filter))
    single = jax.jit(cbf.safety_filter)
    z, ud = jnp.asarray(x[:, :4]), jnp.asarray(u)
    many = _median(lambda: batched(z, ud).block_until_ready(), repeats)
    one = _median(lambda: single(z[0], ud[0]).block_until_ready(), repeats * 10)
    diff = np.abs(np.asarray(batched(z, ud)) - ours)[~infeasible].max()
    return [
        (
            "HOCBF, point mass and a disc, batch 1000 (cbfpy, qpax hard QP, jit + vmap)",
            f"{many / 1000 * 1e6:.2f} µs/item ({many * 1e3:.2f} ms/call); largest difference to ours {diff:.1e} "
            f"on the {int((~infeasible).sum())} feasible items",
        ),
        ("HOCBF, point mass and a disc, one state (cbfpy, jit)", f"{one * 1e6:.0f} µs/call"),
    ]


def bench_cbf(quick: bool) -> list[tuple[str, str]]:
    """Rows for `slide bench`: the arm scene (batch 100 and 20 steps when quick, else 1000 and 150),
    then the point mass beside cbfpy."""
    batch, steps = (100, 20) if quick else (1000, 150)
    return arm_rows(batch, steps) + point_mass_rows(quick)


if __name__ == "__main__":
    import sys

    for label, value in bench_cbf(quick="--quick" in sys.argv):
        print(f"| {label} | {value} |")
