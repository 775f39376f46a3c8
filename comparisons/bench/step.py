"""`slide bench`: one training env step of each reach-avoid method, broken down into its parts, each
beside its arithmetic floor.

The parts of a collection step at the solver's batch (SolverConfig.n_envs), as trained (compiled game):
the game step (dynamics, with the observation and margins fused into the same compiled call for the
arm game), SLIDE's nominal plan, the predictor's features, trunk and bound heads (belief games), and
the robot's and adversary's policies (one sample each, as collection draws them). Bookkeeping is the
game step's measured CPU time less its parts measured alone (history push, concatenations, caches).

The floor of a part is its arithmetic at the machine's measured rate in the same run: torch parts count
their FLOPs (torch.utils.flop_counter), compiled CasADi parts their instructions (one operation each),
both at the float32 matrix-product rate of one thread (a large GEMM) -- a floor no small call reaches,
so the ratio says how far each part is from its arithmetic.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import torch
from torch.utils.flop_counter import FlopCounterMode

__all__ = ["bench_step_breakdown", "interleaved_cpu_times", "matmul_rate", "torch_flops"]


def interleaved_cpu_times(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Median process CPU seconds per call of each function, timed in interleaved rounds."""
    for fn in fns.values():
        fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t = time.process_time()
            fn()
            times[k].append(time.process_time() - t)
    return {k: statistics.median(v) for k, v in times.items()}


def matmul_rate(size: int = 512, repeats: int = 10) -> float:
    """Float32 FLOP/s of a size x size matrix product at torch's current thread count (the best of
    `repeats`, in process CPU time)."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    best = float("inf")
    for _ in range(repeats + 1):
        t = time.process_time()
        a @ b
        best = min(best, time.process_time() - t)
    return 2 * size**3 / max(best, 1e-9)


def torch_flops(fn: Callable[[], object]) -> int:
    """FLOPs of one call of `fn`, as torch's flop counter counts them (matrix products)."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def _casadi_ops(batched, n: int) -> int:
    """Instructions of a CasADi function's batched call (each one operation, per item); a compiled one
    counts those of the SX function it was compiled from (`sx_instructions`, slide.casadi_batch)."""
    f = batched.function
    return int(getattr(f, "sx_instructions", None) or f.n_instructions()) * n


def _method_games(quick: bool):
    from slide.belief_games import BeliefGame
    from slide.games import ArmGame
    from slide.predictors import BehaviorPredictor, PredictorConfig

    games = [("Robust-RA", lambda: ArmGame(jit=True))]
    if not quick:  # compiling SLIDE's plan takes about 10 s
        games += [
            ("Marginal-RA", lambda: BeliefGame(BehaviorPredictor(PredictorConfig(kind="marginal")), jit=True)),
            ("SLIDE", lambda: BeliefGame(BehaviorPredictor(PredictorConfig(kind="cbp")), jit=True)),
        ]
    return games


def _parts(game, n: int, hidden: int, depth: int) -> dict[str, tuple[Callable[[], object], float | None]]:
    """name -> (one call at batch n, its operation count or None) of every part of a collection step."""
    from slide.belief_games import BeliefGame
    from slide.predictors import make_features
    from slide.reach_avoid.networks import SquashedGaussianActor

    state = game.reset(n, torch.Generator().manual_seed(0))
    u = torch.zeros(n, 2)

    def game_step():
        s = game.step(state, u, u)
        game.observe(s), game.adversary_box(s), game.target_margin(s), game.failure_margin(s)

    dynamics = game._step_and_query
    x = state[:, :8]
    parts: dict[str, tuple[Callable[[], object], float | None]] = {
        "game step": (game_step, None),
        "dynamics (compiled step and queries)": (lambda: dynamics(x, u.double(), u.double()), _casadi_ops(dynamics, n)),
    }
    if isinstance(game, BeliefGame):
        _, rh, hh = game._split(state)
        plan = game.plan(x) if game.conditional else None
        if game.conditional:
            parts["nominal plan (compiled)"] = (lambda: game.plan(x), _casadi_ops(game._plan._batched, n))
        objects, classes = game.scene.objects, game.scene.object_classes
        parts["predictor features"] = (lambda: make_features(rh, hh, objects, classes, plan), None)
        feats = make_features(rh, hh, objects, classes, plan)
        lo, hi = game.scene.human_low.float(), game.scene.human_high.float()
        predict = game.predictor.belief_and_bound
        parts["predictor and bound (fused heads)"] = (
            lambda: predict(feats, lo, hi),
            torch_flops(lambda: predict(feats, lo, hi)),
        )
    obs = game.observe(state).float()
    actors = [SquashedGaussianActor(game.obs_dim, 2, hidden, depth) for _ in range(2)]

    def policies():
        with torch.no_grad():
            for actor in actors:
                actor.act(obs)

    parts["policies (robot and adversary, one sample each)"] = (policies, torch_flops(policies))
    return parts


def bench_step_breakdown(quick: bool) -> list[tuple[str, str]]:
    """Rows: each method's collection step, part by part (CPU ms per call, one torch thread, interleaved
    rounds), each beside its floor; bookkeeping = the game step less its parts."""
    from slide.presets import PAPER

    n, rows = PAPER.n_envs, []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        rate = matmul_rate()
        for method, make in _method_games(quick):
            parts = _parts(make(), n, PAPER.hidden, PAPER.depth)
            t = interleaved_cpu_times({k: fn for k, (fn, _) in parts.items()}, 3 if quick else 30)
            inside = [k for k in parts if k not in ("game step", "policies (robot and adversary, one sample each)")]
            rest = t["game step"] - sum(t[k] for k in inside)
            for k, (_, ops) in parts.items():
                floor = (
                    ""
                    if ops is None
                    else f"; floor {ops / rate * 1e3:.4f} ms ({ops / 1e6:.2f} M ops, {t[k] * rate / ops:.0f}x)"
                )
                rows.append((f"{method}, {k}, {n} envs", f"{t[k] * 1e3:.3f} ms CPU{floor}"))
            rows.append((f"{method}, bookkeeping (game step less its parts), {n} envs", f"{rest * 1e3:.3f} ms CPU"))
    finally:
        torch.set_num_threads(threads)
    rows.append(("float32 matrix-product rate (512 x 512, one thread): the floors' rate", f"{rate / 1e9:.1f} GFLOP/s"))
    return rows
