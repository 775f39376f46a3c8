#!/usr/bin/env python
"""Known-answer check of the reach-avoid solver on the double integrator (full-size run).

Trains the solver, solves the same game by grid value iteration, and writes into ``--out``:
``result.json`` (sign agreement, closed-loop rates, config, command, wall time),
``double_integrator_value.png`` (learned zero level vs the grid's), ``train_log.jsonl`` and
``solver.pt`` (the trained networks, no replay buffer).  ``--resume`` continues an interrupted run
from ``run_checkpoint.pt`` in the same folder.

    .venv/bin/python experiments/double_integrator_check.py --out experiments/results/double_integrator/
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from comparisons.bench.double_integrator import DoubleIntegratorGame, GridSolution, solve_grid  # noqa: E402
from slide.io import atomic_write_text, save_figure  # noqa: E402
from slide.reach_avoid import ReachAvoidSolver, SolverConfig  # noqa: E402

# Full-size run: wider/deeper nets and 4x the test's gradient steps, same schedule proportions.
FULL_CONFIG = dict(
    hidden=128,
    depth=3,
    n_envs=128,
    buffer_size=1_000_000,
    learning_starts=10_000,
    batch_size=256,
    lr_critic=1e-3,
    lr_actor=1e-3,
    lr_alpha=1e-3,
    tau=0.05,
    pretrain_robot_steps=20_000,
    pretrain_adversary_steps=10_000,
    alternate_steps=42_000,
    adversary_block=3_000,
    robot_block=4_000,
    gamma_anneal_steps=40_000,
    eval_envs=256,
    log_every=2_000,
    checkpoint_every=10_000,
)
# The slow test's configuration (tests/test_reach_avoid.py), for a quick look.
TEST_CONFIG = dict(
    hidden=64,
    depth=2,
    n_envs=64,
    buffer_size=300_000,
    learning_starts=5_000,
    batch_size=256,
    lr_critic=1e-3,
    lr_actor=1e-3,
    lr_alpha=1e-3,
    tau=0.05,
    pretrain_robot_steps=6_000,
    pretrain_adversary_steps=3_000,
    alternate_steps=9_000,
    adversary_block=1_500,
    robot_block=1_500,
    gamma_anneal_steps=12_000,
    eval_envs=128,
    log_every=3_000,
)


def closed_loop(
    solver: ReachAvoidSolver, game: DoubleIntegratorGame, x0: torch.Tensor, adversary: str, steps: int
) -> np.ndarray:
    """Outcome per start state (1 success, 2 failure, 0 timeout) with the deterministic robot policy."""
    x, out = x0.clone(), np.zeros(len(x0), dtype=int)
    for _ in range(steps + 1):
        l, g = game.target_margin(x).numpy(), game.failure_margin(x).numpy()
        live = out == 0
        out[live & (g > 0)] = 2
        out[live & (g <= 0) & (l <= 0)] = 1
        u_r = solver.robot_policy(x)
        lo, hi = game.adversary_box(x)
        if adversary == "learned":
            u_a = solver.adversary_policy(x, lo, hi)
        elif adversary == "zero":
            u_a = torch.zeros_like(u_r)
        else:  # "bang-bang": always oppose the robot at full strength
            u_a = torch.where(u_r >= 0, lo, hi)
        x = game.step(x, u_r, u_a)
    return out


def same_sign(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of entries where a and b agree on V <= 0."""
    return float(((a <= 0) == (b <= 0)).mean())


def parent_agreement(fine: GridSolution, coarse: GridSolution) -> float:
    """Sign agreement of each fine cell with the coarse cell containing it (grid-resolution check)."""
    r = len(fine.p) // len(coarse.p)
    up = np.repeat(np.repeat(coarse.value <= 0, r, axis=0), r, axis=1)
    return float((up == (fine.value <= 0)).mean())


def plot(path: Path, ref: GridSolution, learned: np.ndarray, agreement: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.lines
    import matplotlib.patches
    import matplotlib.pyplot as plt

    hp, hv = (ref.p[1] - ref.p[0]) / 2, (ref.v[1] - ref.v[0]) / 2
    ext = [ref.p[0] - hp, ref.p[-1] + hp, ref.v[0] - hv, ref.v[-1] + hv]  # cell edges
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.6), constrained_layout=True)
    for a, z, title in (
        (ax[0], ref.value, "grid value iteration (γ = 1)"),
        (ax[1], learned, "learned V(x) = Q(x, π_R(x), π_A(x))"),
    ):
        im = a.imshow(z.T, origin="lower", extent=ext, cmap="RdBu_r", vmin=-0.4, vmax=0.4, aspect="auto")
        a.contour(ref.p, ref.v, ref.value.T, levels=[0], colors="k", linewidths=1.5)
        a.set_title(title)
    ax[1].contour(ref.p, ref.v, learned.T, levels=[0], colors="lime", linewidths=1.5, linestyles="--")
    fig.colorbar(im, ax=ax[:2], shrink=0.85, label="value (V <= 0: reach-avoid set)")
    gs, ls = ref.value <= 0, learned <= 0
    cls = np.where(gs & ls, 0, np.where(~gs & ~ls, 1, np.where(ls, 2, 3)))
    colors = ["#9ecae1", "#fcbba1", "#d62728", "#1f3a93"]
    cmap = matplotlib.colors.ListedColormap(colors)
    ax[2].imshow(cls.T, origin="lower", extent=ext, cmap=cmap, vmin=-0.5, vmax=3.5, aspect="auto")
    ax[2].contour(ref.p, ref.v, ref.value.T, levels=[0], colors="k", linewidths=1.5)
    ax[2].contour(ref.p, ref.v, learned.T, levels=[0], colors="lime", linewidths=1.5, linestyles="--")
    ax[2].set_title(f"sign agreement {agreement:.1%}")
    names = ["both safe", "both unsafe", "learned safe only", "grid safe only"]
    handles = [matplotlib.patches.Patch(color=c, label=n) for c, n in zip(colors, names)]
    handles += [
        matplotlib.lines.Line2D([], [], color="k", label="grid V = 0"),
        matplotlib.lines.Line2D([], [], color="lime", ls="--", label="learned V = 0"),
    ]
    ax[2].legend(handles=handles, loc="lower right", fontsize=7, framealpha=0.85)
    for a in ax:
        a.set_xlabel("position p")
        a.set_ylabel("velocity v")
    save_figure(fig, path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--grid", type=int, default=200, help="grid cells per axis for value iteration")
    ap.add_argument("--size", choices=["full", "test"], default="full")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--resume", action="store_true", help="continue from --out/run_checkpoint.pt")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    t_start = time.perf_counter()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    game = DoubleIntegratorGame()
    prm = game.params

    t = time.perf_counter()
    ref = solve_grid(prm, n=args.grid, n_actions=41)
    t_grid = time.perf_counter() - t
    coarse = solve_grid(prm, n=args.grid // 2, n_actions=21)
    maxmin = solve_grid(prm, n=args.grid, n_actions=41, order="maxmin")

    ck, log = out / "run_checkpoint.pt", out / "train_log.jsonl"
    if args.resume:
        solver = ReachAvoidSolver.resume(ck, game)
    else:
        log.unlink(missing_ok=True)
        solver = ReachAvoidSolver(
            game, SolverConfig(seed=args.seed, **(FULL_CONFIG if args.size == "full" else TEST_CONFIG))
        )
    cfg = solver.cfg
    disc = solve_grid(prm, n=args.grid, n_actions=41, gamma=cfg.gamma_end)
    t = time.perf_counter()
    solver.train(log_path=log, checkpoint_path=ck)
    t_train = time.perf_counter() - t
    solver.save(out / "solver.pt", training_state=False)  # the deployable result, no replay buffer
    ck.unlink()

    pts = torch.tensor(ref.states(), dtype=torch.float32)
    learned = solver.state_value(pts).numpy().reshape(ref.value.shape)
    gs, ls = (ref.value <= 0).ravel(), (learned <= 0).ravel()
    agreement = float((gs == ls).mean())
    loops = {}
    for adv in ("learned", "bang-bang", "zero"):
        o = closed_loop(solver, game, pts, adv, steps=2 * game.max_steps)
        loops[adv] = {
            "success_from_grid_safe": float((o[gs] == 1).mean()),
            "failure_from_grid_safe": float((o[gs] == 2).mean()),
            "success_from_grid_unsafe": float((o[~gs] == 1).mean()),
            "success_where_learned_safe": float((o[ls] == 1).mean()) if ls.any() else None,
        }
    plot(out / "double_integrator_value.png", ref, learned, agreement)
    records = [json.loads(x) for x in log.read_text().splitlines()] if log.exists() else []
    last = records[-1] if records else {}
    result = {
        "sign_agreement": agreement,
        "false_safe_fraction": float((ls & ~gs).mean()),
        "false_unsafe_fraction": float((~ls & gs).mean()),
        "grid_safe_fraction": float(gs.mean()),
        "learned_safe_fraction": float(ls.mean()),
        "evaluation_points": f"{args.grid}x{args.grid} cell centres of the domain, none excluded",
        "grid": {
            "cells_per_axis": args.grid,
            "robot_actions": 41,
            "iterations": ref.iterations,
            "converged": ref.converged,
            "wall_time_s": round(t_grid, 2),
            "agreement_with_half_resolution": parent_agreement(ref, coarse),
            "agreement_with_robot_moving_second": same_sign(maxmin.value, ref.value),
            f"agreement_with_discounted_gamma_{cfg.gamma_end}": same_sign(disc.value, ref.value),
            "learned_agreement_with_discounted": same_sign(disc.value, learned),
        },
        "closed_loop_deterministic_policies": loops,
        "training": {
            "grad_steps": solver.grad_steps,
            "env_steps": solver.env_steps,
            "wall_time_s": round(t_train, 1),
            "total_wall_time_s_incl_resumes": round(solver.wall_time, 1),
            "grad_steps_per_s": solver.grad_steps / max(solver.wall_time, 1e-9),
            "env_steps_per_s": solver.env_steps / max(solver.wall_time, 1e-9),
            "final_log_record": last,
        },
        "config": cfg.to_dict(),
        "game": asdict(prm),
        "command": " ".join(shlex.quote(a) for a in [sys.executable, *sys.argv]),
        "wall_time_s": round(time.perf_counter() - t_start, 1),
        "machine": {"platform": platform.platform(), "torch": torch.__version__, "threads": torch.get_num_threads()},
    }
    atomic_write_text(out / "result.json", json.dumps(result, indent=2) + "\n")
    print(f"sign agreement {agreement:.4f} (grid {args.grid}x{args.grid}); wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
