"""Does a learned value certify its start states? A diagnostic for issues 5 and 7.

For each trial's start state, V(x0) = Q(x0, π_R(x0), π_H(x0)) with the trained adversary projected
into the game's admissible box; V <= 0 claims the robot reaches an object without a collision
whatever the (admissible) human does. This script rolls the policy out against a simulated human
and reports how often the claim held: collisions among starts with V(x0) <= 0 and with V(x0) > 0.

    python experiments/value_certificate_check.py --method robust-ra --seed 1
    python experiments/value_certificate_check.py --method slide --seed 2 --policy-dir runs/slide/export
    python experiments/value_certificate_check.py --scene viscous --policy-dir paper_results/checkpoints/viscous/robust-ra
    python experiments/value_certificate_check.py --bins 0,0.5,1  # also collisions per V(x0) range
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch

from comparisons.cli.predictors import scene_arg
from comparisons.evaluate import Trials, run_closed_loop
from slide.config import scene_config
from slide.deploy import policy_controller
from slide.humans import check_human_kind
from slide.policy_io import POLICY_METHODS, load_policy
from slide.scene import Scene


@torch.no_grad()
def start_values(solver, game, states: torch.Tensor) -> torch.Tensor:
    """V(x0) (B,) at the policies' own actions, the adversary's inside its admissible box."""
    game_state = game.track(None, states)
    obs = game.observe(game_state)
    lo, hi = game.adversary_box(game_state)
    return solver.value(obs, solver.robot_policy(obs), solver.adversary_policy(obs, lo, hi))


def parse_edges(text: str) -> list[float]:
    """`--bins` as sorted finite V(x0) edges; a bad list is refused by name."""
    try:
        edges = sorted(float(e) for e in text.split(","))
    except ValueError:
        raise ValueError(f"--bins wants comma-separated numbers, e.g. 0,0.5,1; got {text!r}") from None
    if not all(math.isfinite(e) for e in edges):
        raise ValueError(f"--bins edges must be finite, got {text!r}")
    return edges


def value_bins(v0: np.ndarray, edges: list[float]) -> dict[str, np.ndarray]:
    """Boolean rows per V(x0) range: (-inf, e0], (e0, e1], ..., (e_last, inf)."""
    bounds = [-math.inf, *edges, math.inf]
    return {f"({lo:g}, {hi:g}]": (v0 > lo) & (v0 <= hi) for lo, hi in zip(bounds[:-1], bounds[1:])}


def main(argv: list[str] | None = None) -> dict[str, int]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="robust-ra", choices=POLICY_METHODS)
    ap.add_argument("--human", default="influenceable")
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--policy-dir", default=None, help="checkpoint folder (default: the shipped one)")
    ap.add_argument(
        "--bins",
        default=None,
        help="comma-separated V(x0) edges for a per-range breakdown "
        "(e.g. 0,0.5,1: a failure penalty P puts forced collisions near P + 0.05)",
    )
    scene_arg(ap)
    args = ap.parse_args(argv)
    edges = parse_edges(args.bins) if args.bins is not None else []
    check_human_kind(args.human)
    torch.set_num_threads(1)

    scene = Scene(scene_config(args.scene))
    solver, game = load_policy(args.method, args.policy_dir, scene.config)
    trials = Trials.sample(scene, args.trials, args.seed)
    v0 = start_values(solver, game, trials.states).numpy()
    out = run_closed_loop(scene, policy_controller(solver, game), args.human, trials, progress=False)
    col = out.collision
    safe = v0 <= 0
    print(
        f"{args.method} vs the {args.human} human, {args.trials} trials, seed {args.seed}: "
        f"{100 * col.mean():.1f}% collisions, {100 * out.completion.mean():.1f}% completions"
    )
    print(
        f"start states the value certifies (V(x0) <= 0): {safe.sum()} ({100 * safe.mean():.1f}%), "
        f"of which collided: {col[safe].sum()}"
    )
    print(
        f"start states it does not (V(x0) > 0): {(~safe).sum()}, of which collided: {col[~safe].sum()} "
        f"({100 * col[~safe].mean() if (~safe).any() else 0.0:.1f}%)"
    )
    for name, rows in (value_bins(v0, edges) if edges else {}).items():
        print(
            f"V(x0) in {name}: {rows.sum()} starts ({100 * rows.mean():.1f}%), collided {col[rows].sum()}, "
            f"completed {out.completion[rows].sum()}"
        )
    return {
        "certified": int(safe.sum()),
        "certified_collided": int(col[safe].sum()),
        "uncertified": int((~safe).sum()),
        "uncertified_collided": int(col[~safe].sum()),
        "collisions": int(col.sum()),
    }


if __name__ == "__main__":
    try:
        main()
    except (FileNotFoundError, ValueError) as e:  # a missing checkpoint or a bad name: one line
        raise SystemExit(f"value_certificate_check: error: {e}") from None
