"""`slide bench`: per-item costs and throughputs, written to paper_results/benchmarks.md.

Benchmarks report rates and per-item costs (medians over repeats), never pass/fail; the wall times
of whole evaluations are measured end to end. Each section is a function returning table rows.
"""

from __future__ import annotations

import platform
import statistics
import time
from collections.abc import Callable
from datetime import datetime, timezone
from functools import partial

import torch

from comparisons.bench.step import bench_step_breakdown, interleaved_cpu_times
from comparisons.bench.table1 import bench_table1
from slide.io import atomic_write_text
from slide.nominal import NominalController
from slide.scene import Scene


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
        dt = _median_time(partial(scene.step, x, u, u), 3 if quick else 20)
        rows.append(
            (
                f"scene step, {n} envs (both arms, {scene.config.substeps} RK4 substeps)",
                f"{n / dt:,.0f} env-steps/s ({dt * 1e3:.2f} ms/step)",
            )
        )
    return rows


def bench_nominal(quick: bool) -> list[tuple[str, str]]:
    scene = Scene()
    ctrl = NominalController(scene)
    rows = []
    for n in (1, 1000):
        x = scene.sample_initial_states(n, torch.Generator().manual_seed(0)).numpy()
        dt = _median_time(partial(ctrl, x), 5 if quick else 50)
        rows.append(
            (
                f"NoSafety controller, batch {n} (mapped CasADi Function)",
                f"{dt / n * 1e6:.2f} µs/item ({dt * 1e3:.3f} ms/call)",
            )
        )
    return rows


def bench_evaluation(quick: bool) -> list[tuple[str, str]]:
    from comparisons.reports.tables import evaluate_methods

    trials = 100 if quick else 1000
    t = time.perf_counter()
    evaluate_methods("nosafety", "influenceable", trials, 0, progress=False)
    wall = time.perf_counter() - t
    return [(f"`slide evaluate --methods nosafety --trials {trials}` (influenceable)", f"{wall:.1f} s wall")]


def bench_ssa(quick: bool) -> list[tuple[str, str]]:
    from comparisons.bench.ssa import benchmark_ssa

    batch = 100 if quick else 1000
    both = benchmark_ssa(batch=batch, steps=20 if quick else 150)
    r, osqp = both["exact"], both["per_item"]  # the default exact 2-D solver, beside OSQP (the alternative back end)
    t = time.perf_counter()
    from comparisons.reports.tables import evaluate_methods

    evaluate_methods("ssa", "influenceable", batch, 0, progress=False)
    wall = time.perf_counter() - t
    return [
        (
            f"SSA filter per step, batch {batch}, exact 2-D QP (default)",
            f"median {r['median_step_ms']:.1f} ms "
            f"({r['median_us_per_item']:.1f} µs/item), p90 {r['p90_step_ms']:.1f} ms",
        ),
        (
            f"SSA filter per step, batch {batch}, OSQP per item (before)",
            f"median {osqp['median_step_ms']:.1f} ms "
            f"({osqp['median_us_per_item']:.1f} µs/item; {osqp['median_us_per_item'] / r['median_us_per_item']:.2f}x "
            "the exact solver's)",
        ),
        ("SSA intervention share (steps of running trials)", f"{100 * r['intervention_share']:.1f}%"),
        (f"`slide evaluate --methods ssa --trials {batch}` (influenceable)", f"{wall:.1f} s wall"),
    ]


def bench_predictor(quick: bool) -> list[tuple[str, str]]:
    from comparisons.reports.prediction_tables import bench_predictor_bound

    return bench_predictor_bound(quick)


def bench_solver(quick: bool) -> list[tuple[str, str]]:
    """The solver's gradient step beside a textbook two-player SAC update and the reference update
    (one network at a time, the plain update the fast one matches) of the same networks and batch,
    timed in interleaved rounds of one process (comparisons.bench.update): steps/s by the wall clock
    and by this process's CPU time (which a loaded machine disturbs less), the fast update at one
    thread and at two."""
    from comparisons.bench.update import update_rates
    from slide.presets import PAPER as ARM_SOLVER

    rows = []
    for obs_dim, what in ((24, "Robust-RA (24-D)"), (39, "Marginal-RA / SLIDE (39-D)")):
        r = update_rates(
            obs_dim=obs_dim,
            hidden=ARM_SOLVER.hidden,
            depth=ARM_SOLVER.depth,
            batch_size=ARM_SOLVER.batch_size,
            rounds=3 if quick else 9,
            steps_per_round=5 if quick else 20,
            threads=(1, 2),
        )["rates"]
        base = r["textbook@1"]
        cells = "; ".join(
            f"{k.replace('@', ' @ ')} thread(s) {v['wall']:.1f} steps/s wall ({v['wall'] / base['wall']:.2f}x), "
            f"{v['cpu']:.1f} per CPU-s ({v['cpu'] / base['cpu']:.2f}x)"
            for k, v in r.items()
        )
        rows.append(
            (
                f"reach-avoid SAC update, {what}, {ARM_SOLVER.depth}x{ARM_SOLVER.hidden} MLPs, "
                f"batch {ARM_SOLVER.batch_size}: textbook SAC, reference (plain) update, fast",
                cells,
            )
        )
    return rows


def bench_plan(quick: bool) -> list[tuple[str, str]]:
    """SLIDE's 2 s nominal plan at the solver's batch on the viscous-drive scene (6 RK4 substeps
    per period, as in training): the torch rollout against the one CasADi Function of the rollout,
    in CasADi's virtual machine and compiled to C (as in training)."""
    from slide.belief_games import plan_substeps
    from slide.config import viscous_drive_scene
    from slide.nominal import NominalPlan, nominal_plan
    from slide.presets import PAPER as ARM_SOLVER

    scene, n, steps = Scene(viscous_drive_scene()), ARM_SOLVER.n_envs, 20
    sub = plan_substeps(scene.config)
    x = scene.sample_initial_states(n, torch.Generator().manual_seed(0))
    reps = 3 if quick else 20
    torch_dt = _median_time(lambda: nominal_plan(scene, x, steps, substeps=sub), reps)
    rows = [
        (
            f"nominal plan, {n} envs x {steps} periods x {sub} substeps, torch (eager)",
            f"{torch_dt / n * 1e6:,.0f} us/env ({torch_dt * 1e3:.1f} ms/call)",
        )
    ]
    for jit in (False, True):
        plan = NominalPlan(scene, steps, sub, jit=jit)
        what = "compiled to C (training)" if plan.compiled else "CasADi virtual machine"
        dt = _median_time(partial(plan, x), reps)
        rows.append(
            (
                f"nominal plan, same, one CasADi Function, {what}",
                f"{dt / n * 1e6:,.0f} us/env ({dt * 1e3:.1f} ms/call; {torch_dt / dt:.1f}x torch)",
            )
        )
    return rows


def _compiled_step_torch_queries(game):
    """The game with a compiled scene step (what ArmGame(jit=True) stepped with) and, for SLIDE, a
    compiled plan, but torch queries: the older training path."""
    from slide.belief_games import BeliefGame
    from slide.nominal import NominalPlan
    from slide.scene import CompiledSceneStep

    game.scene.step = CompiledSceneStep(game.scene.config)
    if isinstance(game, BeliefGame) and game.conditional:
        game._plan = NominalPlan(game.scene, game.plan_steps, game.plan_substeps, jit=True)
    return game


def _game_makers(quick: bool) -> list[tuple[str, Callable]]:
    """(name, make(jit) -> game) of the arm game and, unless quick, both belief games."""
    from slide.belief_games import BeliefGame
    from slide.games import ArmGame
    from slide.predictors import BehaviorPredictor, PredictorConfig

    makers: list[tuple[str, Callable]] = [("Robust-RA (arm game)", lambda jit: ArmGame(jit=jit))]
    if not quick:  # compiling SLIDE's plan takes about 10 s
        makers += [
            (
                "Marginal-RA (belief game, marginal predictor)",
                lambda jit: BeliefGame(BehaviorPredictor(PredictorConfig(kind="marginal")), jit=jit),
            ),
            (
                "SLIDE (belief game, CBP + 2 s nominal plan)",
                lambda jit: BeliefGame(BehaviorPredictor(PredictorConfig(kind="cbp")), jit=jit),
            ),
        ]
    return makers


def _game_step_timers(games: dict, n: int) -> dict[str, Callable[[], object]]:
    """One env step of each game (step, observation, adversary box, margins) from the same n states,
    and the two arms' dynamics alone (the compiled scene step) as "dynamics"."""
    from slide.scene import STATE_DIM, CompiledSceneStep

    state = games["as deployed"].reset(n, torch.Generator().manual_seed(0))
    u = torch.zeros(n, 2)
    dynamics = CompiledSceneStep(games["as deployed"].scene.config)
    timers: dict[str, Callable[[], object]] = {
        "dynamics": partial(dynamics, state[:, :STATE_DIM], u.double(), u.double())
    }
    for how, game in games.items():

        def one(game=game, state=state, u=u):
            s = game.step(state, u, u)
            game.observe(s), game.adversary_box(s), game.target_margin(s), game.failure_margin(s)

        timers[how] = one
    return timers


def bench_games(quick: bool) -> list[tuple[str, str]]:
    """One training env step of each game (step, observation, adversary box, margins) at the
    solver's batch, each beside the two arms' dynamics alone (the compiled scene step, same batch
    and substeps) in the same rounds: as deployed (torch scene, SLIDE's plan in CasADi's virtual
    machine), with a compiled scene step and plan but torch queries (the older training path) and as trained
    now (step and queries in one compiled call). Belief games use an untrained predictor
    of the right shape (the cost does not depend on the weights). CPU time of this process, one
    torch thread."""
    from slide.presets import PAPER as ARM_SOLVER

    n, rows = ARM_SOLVER.n_envs, []
    for what, make in _game_makers(quick):
        games = {
            "as deployed": make(False),
            "compiled step, torch queries": _compiled_step_torch_queries(make(False)),
            "trained now (compiled)": make(True),
        }
        timers = _game_step_timers(games, n)
        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # as the update's references: one thread, whatever the machine's load
        try:
            t = interleaved_cpu_times(timers, 3 if quick else 20)
        finally:
            torch.set_num_threads(threads)
        for how in games:
            rows.append(
                (
                    f"game step, {what}, {how}, {n} envs",
                    f"{t[how] * 1e3:.2f} ms CPU/step = {t[how] / t['dynamics']:.1f}x the dynamics alone "
                    f"({t['dynamics'] * 1e3:.2f} ms, compiled scene step, "
                    f"{games['as deployed'].scene.config.substeps} substeps)",
                )
            )
    gen = torch.Generator().manual_seed(1)
    dt = _median_time(lambda: games["as deployed"].reset(5, gen), 5 if quick else 50)
    rows.append(
        ("reset of 5 finished envs (rejection sampling, 8 candidates per state and round)", f"{dt * 1e3:.1f} ms/call")
    )
    return rows


def bench_collect(quick: bool) -> list[tuple[str, str]]:
    """One training env step as the solver takes it (act uniformly, step, observe, store, reset the
    finished envs) on Marginal-RA's belief game compiled as in training: resets one call per env
    step against the reset pool (SolverConfig.reset_pool)."""

    from slide.belief_games import BeliefGame
    from slide.predictors import BehaviorPredictor, PredictorConfig
    from slide.presets import PAPER as ARM_SOLVER
    from slide.reach_avoid.solver import ReachAvoidSolver

    game = BeliefGame(BehaviorPredictor(PredictorConfig(kind="marginal")), jit=not quick)
    rows, base = [], None
    for pool in (0, ARM_SOLVER.reset_pool or 1024):
        solver = ReachAvoidSolver(game, ARM_SOLVER.replace(reset_pool=pool, buffer_size=20_000))
        solver._init_training()
        for _ in range(3 if quick else 20):  # past the first episodes' ends
            solver._collect(None)
        if pool:  # start the timed window on a full pool: the quick run's few steps then hold no refill,
            solver._pool = None  # and the full run's 150 steps amortise the refills they hold
            solver._fresh_states(0)
        n = 3 if quick else 150
        t = time.perf_counter()
        for _ in range(n):
            solver._collect(None)
        dt = (time.perf_counter() - t) / n
        base = base or dt
        rows.append(
            (
                f"solver env step, Marginal-RA game, {ARM_SOLVER.n_envs} envs, reset_pool {pool}",
                f"{dt * 1e3:.1f} ms/step ({base / dt:.2f}x the per-step resets)",
            )
        )
    return rows


def bench_shield(quick: bool) -> list[tuple[str, str]]:
    """The rollout shield around the shipped Robust-RA policy (1 s imagined, 9 x 9 candidates), per
    item against the bare policy: as deployed (margin 0; the share flagged is printed) and with
    every nominal flagged (margin 10 m forces it: 81 candidate rollouts per item)."""
    from safefilters.rollout_shield import RolloutShieldConfig
    from slide.deploy import policy_controller, shielded_policy_controller
    from slide.paths import policy_dir
    from slide.policy_io import load_policy

    if not (policy_dir("robust-ra") / "policy.pt").is_file():
        return [("rollout shield", f"no {policy_dir('robust-ra') / 'policy.pt'}")]
    solver, game = load_policy("robust-ra")
    n = 100 if quick else 1000
    x = game.scene.sample_initial_states(n, torch.Generator().manual_seed(0)).numpy()
    bare = _median_time(lambda: policy_controller(solver, game)(x), 3 if quick else 10)
    rows = [(f"Robust-RA policy, batch {n} (bare)", f"{bare / n * 1e6:.1f} µs/item")]
    for what, margin in (("as deployed, margin 0", 0.0), ("every nominal flagged", 10.0)):
        ctrl = shielded_policy_controller(solver, game, RolloutShieldConfig(margin=margin))
        dt = _median_time(partial(ctrl, x), 2 if quick else 5)
        assert ctrl.last_report is not None  # the shield reports every call
        flagged = ctrl.last_report.intervened.mean()
        rows.append(
            (
                f"Robust-RA + rollout shield, batch {n}, {what} ({100 * flagged:.0f}% flagged)",
                f"{dt / n * 1e6:,.0f} µs/item ({dt / bare:,.0f}x the bare policy)",
            )
        )
    return rows


def bench_training_runs(quick: bool) -> list[tuple[str, str]]:
    """What the shipped training runs measured (their meta.json): wall time, rates, time split."""
    import json

    from slide.paths import policy_dir
    from slide.policy_io import POLICY_METHODS

    rows = []
    for method in POLICY_METHODS:
        meta_path = policy_dir(method) / "meta.json"
        if not meta_path.is_file():
            rows.append((method, f"no {meta_path}"))
            continue
        m = json.loads(meta_path.read_text())
        wall = m["wall_time_s"]
        split = m.get("time_split_s") or {}
        n_envs = (m.get("config", {}).get("solver") or {}).get("n_envs", 128)
        batches = max(m["env_steps"] / n_envs, 1)

        # per item: a gradient step, or a batched env step
        def cost(k: str, v: float, m=m, batches=batches, n_envs=n_envs) -> str:
            if k == "update":
                return f" ({1e3 * v / m['grad_steps']:.1f} ms/gradient step)"
            if k in ("act", "env", "simulate", "plan", "predictor"):  # parts of every batched env step
                return f" ({1e3 * v / batches:.1f} ms/env step of {n_envs} envs)"
            return ""  # leaderboard evaluation, checkpoints, logging, the rest: no per-item cost

        parts = ", ".join(
            f"{k} {100 * v / wall:.0f}%{cost(k, v)}" for k, v in sorted(split.items(), key=lambda kv: -kv[1])
        )
        rows.append(
            (
                f"`{m['command']}` (shipped run)",
                f"{m['grad_steps']:,} gradient steps in {wall / 60:.1f} min: "
                f"{m['grad_steps'] / wall:.1f} gradient steps/s, {m['env_steps'] / wall:,.0f} env steps/s"
                + (f"; time: {parts}" if parts else ""),
            )
        )
    return rows


def _import_seconds(module: str, reps: int) -> tuple[float, bool]:
    """Median seconds of `import module` in fresh interpreters, and whether it loaded torch."""
    import subprocess
    import sys

    code = (
        "import sys, time; t = time.perf_counter(); import " + module + "; "
        "print(time.perf_counter() - t, 'torch' in sys.modules)"
    )
    runs = [
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True) for _ in range(reps)
    ]
    times = [float(r.stdout.split()[0]) for r in runs]
    return statistics.median(times), runs[-1].stdout.split()[1] == "True"


def bench_import(quick: bool) -> list[tuple[str, str]]:
    """`import safefilters` in a fresh interpreter beside `import numpy` (the floor) and `import torch`."""
    reps = 3 if quick else 7
    rows = []
    numpy_s, _ = _import_seconds("numpy", reps)
    for module in ("numpy", "safefilters", "torch"):
        t, torch_loaded = _import_seconds(module, reps)
        rows.append(
            (
                f"import {module} (fresh interpreter, median of {reps})",
                f"{1e3 * t:.0f} ms = {t / numpy_s:.1f}x import numpy; torch loaded: {'yes' if torch_loaded else 'no'}",
            )
        )
    return rows


def _filter_sections() -> list[tuple[str, Callable[[bool], list[tuple[str, str]]]]]:
    from comparisons.bench.cbf import bench_cbf
    from comparisons.bench.mpsf import bench_mpsf

    return [("Control barrier functions", bench_cbf), ("Predictive safety filter", bench_mpsf)]


SECTIONS: list[tuple[str, Callable[[bool], list[tuple[str, str]]]]] = [
    ("Import", bench_import),
    ("Simulator", bench_simulator),
    ("Nominal controller", bench_nominal),
    ("Closed-loop evaluation", bench_evaluation),
    ("Table I's closed loops, on every core and in one process", bench_table1),
    ("Safe Set Algorithm", bench_ssa),
    *_filter_sections(),
    ("Behaviour predictor", bench_predictor),
    ("Reach-avoid solver", bench_solver),
    ("SLIDE's nominal plan", bench_plan),
    ("Training games", bench_games),
    ("One collection step, part by part, beside its arithmetic floor", bench_step_breakdown),
    ("Training env steps", bench_collect),
    ("Rollout shield", bench_shield),
    ("Training runs (from the shipped checkpoints' meta.json, measured while training)", bench_training_runs),
]


def run_benchmarks(
    out: str | None = "paper_results/benchmarks.md",
    quick: bool = False,
    sections: list[tuple[str, Callable[[bool], list[tuple[str, str]]]]] | None = None,
) -> str:
    """Run every section (default: all of `SECTIONS`) and write the Markdown report; return its text."""
    lines = [
        "# Benchmarks",
        "",
        f"Produced by `slide bench` on {datetime.now(timezone.utc):%Y-%m-%d} "
        f"({platform.processor() or platform.machine()}, torch threads {torch.get_num_threads()}"
        f"{', quick sizes' if quick else ''}).",
        "",
    ]
    for title, fn in SECTIONS if sections is None else sections:
        lines += [f"## {title}", "", "| what | measured |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in fn(quick)]
        lines.append("")
    text = "\n".join(lines)
    if out:
        atomic_write_text(out, text)
    return text
