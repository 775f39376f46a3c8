"""Benchmark of the predictive safety filter: time per state at horizons 10 and 20 beside IPOPT on the same problem.

`bench_mpsf(quick)` returns `slide bench` rows. On the double integrator (a linear model: one exact QP per step) and
on the arm scene (a real-time iteration: one linearisation and one QP per step), the filter runs batched over the
states and IPOPT (CasADi nlpsol, the same condensed problem with hard rows, solved to convergence) one state at a
time, both from the same states, nominals and references, in the same run. The filter's rows run in CasADi's
virtual machine here, and on the arm also compiled to C (`build_function`, as the `mpsf` method deploys it); IPOPT's
in the virtual machine.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from safefilters.mpsf import IpoptPredictiveFilter, MPSFConfig, PredictiveSafetyFilter
from safefilters.mpsf_models import ARM_MPSF_CONFIG, ARM_MPSF_SUBSTEPS, arm_model, double_integrator_model
from slide.casadi_batch import build_function
from slide.nominal import NominalController
from slide.scene import Scene

__all__ = ["bench_mpsf"]

A_MAX, X_MAX, DT = 1.0, 0.0, 0.1


def _per_state(fn, states: int, repeats: int) -> float:
    """Median seconds per state of `fn()` over `repeats` calls after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times)) / states


def _double_integrator_states(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n viable states of the wall at X_MAX (|v| <= 2 m/s) and random nominal accelerations."""
    v = rng.uniform(-2, 2, 8 * n)
    p = X_MAX - rng.uniform(0, 3, 8 * n)
    k = np.maximum(0.0, np.floor(v / (A_MAX * DT) + 0.5))
    ok = p + np.maximum(0.0, k * v * DT - A_MAX * DT**2 * k**2 / 2) <= X_MAX
    return np.column_stack([p, v])[ok][:n], rng.uniform(-3, 3, (n, 1))


def _arm_states(scene: Scene, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n scene starts with the human moving (joint speeds up to 1 rad/s) and the nominal torques there."""
    x = scene.sample_initial_states(n, torch.Generator().manual_seed(0)).numpy()
    x[:, 6:8] = np.random.default_rng(0).uniform(-1, 1, (n, 2))
    return x, NominalController(scene)(x)


def _pair(label, make_filter, make_ipopt, x, nominal, ipopt_states, repeats) -> list[tuple[str, str]]:
    f = make_filter()
    ours = _per_state(lambda: f.filter(x, nominal), len(x), repeats)
    ip = make_ipopt()
    xs, ns = x[:ipopt_states], nominal[:ipopt_states]
    ipopt = _per_state(lambda: ip.solve(xs, ns), len(xs), 1)
    return [
        (
            f"{label}: MPSF filter, batch {len(x)}",
            f"{ours * 1e6:,.0f} µs/state; IPOPT {ipopt * 1e3:.2f} ms/state ({ipopt_states} states): "
            f"{ipopt / ours:.0f}x",
        )
    ]


def bench_mpsf(quick: bool) -> list[tuple[str, str]]:
    rng = np.random.default_rng(0)
    rows: list[tuple[str, str]] = []
    n_di, n_arm, n_ip, repeats = (200, 50, 10, 3) if quick else (1000, 200, 50, 10)
    x, nominal = _double_integrator_states(n_di, rng)
    model = double_integrator_model(A_MAX, X_MAX, DT, 10)
    for horizon in (10, 20):
        config = MPSFConfig(horizon=horizon)
        rows += _pair(
            f"double integrator, N = {horizon} (exact QP)",
            lambda config=config: PredictiveSafetyFilter(model, config),
            lambda config=config: IpoptPredictiveFilter(model, config),
            x,
            nominal,
            n_ip,
            repeats,
        )
    scene = Scene()
    c = scene.config
    arm = arm_model(c.robot, c.human, c.dt, ARM_MPSF_SUBSTEPS)
    x, nominal = _arm_states(scene, n_arm)
    jit = lambda name, inputs, outputs: build_function(name, inputs, outputs, jit=True)[0]  # noqa: E731
    for horizon in (10, 20):
        config = MPSFConfig(**{**ARM_MPSF_CONFIG.__dict__, "horizon": horizon})
        for name, build in (("rows in CasADi's VM", None), ("rows compiled to C", jit)):
            rows += _pair(
                f"arm scene, N = {horizon} (real-time iteration, {name})",
                lambda config=config, build=build: PredictiveSafetyFilter(arm, config, build),
                lambda config=config: IpoptPredictiveFilter(arm, config),
                x,
                nominal,
                n_ip // 2,
                max(1, repeats // 2),
            )
    return rows


if __name__ == "__main__":
    import sys

    torch.set_num_threads(1)
    for label, value in bench_mpsf(quick="--quick" in sys.argv):
        print(f"{label}: {value}")
