"""Paired deterministic rollouts, the adversary leaderboard, and the robot's weight average.

After each adversary block of the alternating phase the current adversary joins a leaderboard of
the strongest past adversaries (lowest robot success in paired deterministic rollouts from the
same start states), and the robot's environments then play the current adversary or a member.
The robot is also kept at the start of each alternating cycle so that the export may deploy the
weight average of the last K (`SolverConfig.average_robot`). Each function takes the solver
whose networks and game it uses; none changes training's random streams except through the
draws it documents.
"""

from __future__ import annotations

import copy
from typing import Any, cast

import torch

from ..rollout import rollout
from .networks import SquashedGaussianActor, average_weights, to_box

__all__ = ["evaluate", "update_leaderboard", "draw_adversaries", "robot_candidates", "average_robot"]


@torch.no_grad()
def evaluate(
    solver: Any,
    adversaries: list[SquashedGaussianActor | None],
    n_envs: int | None = None,
    steps: int | None = None,
    seed: int = 0,
    robot: SquashedGaussianActor | None = None,
) -> list[dict]:
    """Paired deterministic rollouts of the robot (default: the solver's) vs each adversary (None =
    uniform random), all from the same start states. Per adversary, the fractions of episodes that
    succeed (reach the target before any failure), fail, or time out."""
    robot = solver.robot if robot is None else robot
    if solver.game is None:
        raise ValueError("evaluate() needs a game; pass game= to load()")
    game, k, dev = solver.game, len(adversaries), solver.device
    n = int(n_envs or solver.cfg.eval_envs)
    steps = int(steps or solver.cfg.eval_steps or game.max_steps)
    gen = torch.Generator().manual_seed(seed)
    rand = torch.Generator(device=dev).manual_seed(seed + 1)

    def step(_: int, s: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        obs = game.observe(s).to(dev, torch.float32)
        lo, hi = [t.to(dev, torch.float32) for t in game.adversary_box(s)]
        u_r = to_box(robot.deterministic(obs), solver.robot_low, solver.robot_high)
        a = torch.empty(n * k, solver.adv_dim, device=dev)
        for i, adv in enumerate(adversaries):
            sl = slice(i * n, (i + 1) * n)
            a[sl] = (
                (2 * torch.rand(n, solver.adv_dim, generator=rand, device=dev) - 1)
                if adv is None
                else adv.deterministic(obs[sl])
            )
        return game.step(s, u_r, to_box(a, lo, hi))

    def margins(s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return game.failure_margin(s), game.target_margin(s)

    # the start states are checked too: a game may start inside its target or failure set
    ep, _ = rollout(game.reset(n, gen).repeat(k, 1), steps, step, margins, check_start=True)
    res = []
    for i in range(k):
        sl = slice(i * n, (i + 1) * n)
        success, failure = ep.completion[sl].float().mean(), ep.collision[sl].float().mean()
        res.append(
            {"success": float(success), "failure": float(failure), "timeout": float(ep.active[sl].float().mean())}
        )
    return res


def draw_adversaries(solver: Any, rows: torch.Tensor) -> None:
    """Assign each env in ``rows`` the current adversary (-1) or a leaderboard member (draws from
    the solver's rng: a softmax on strength for the member, then a coin for the current one)."""
    n = int(rows.numel())
    if n == 0:
        return
    if not solver.leaderboard:
        solver.env_adv[rows] = -1
        return
    strength = torch.tensor([1.0 - m["score"] for m in solver.leaderboard], device=solver.device)
    probs = torch.softmax(solver.cfg.leaderboard_temperature * strength, 0)
    member = torch.multinomial(probs, n, replacement=True, generator=solver.rng)
    use_cur = torch.rand(n, generator=solver.rng, device=solver.device) < solver.cfg.p_current_adversary
    solver.env_adv[rows] = torch.where(use_cur, torch.full_like(member, -1), member)


def update_leaderboard(solver: Any) -> dict:
    """Score the current adversary and every member against the current robot; keep the strongest
    (ties: the older); redraw every environment's adversary. Returns the log fields."""
    cfg = solver.cfg
    snap = copy.deepcopy(solver.adversary).requires_grad_(False)
    cands = solver._lb_modules + [snap]
    borns = [m["born"] for m in solver.leaderboard] + [solver.grad_steps]
    res = evaluate(solver, cands, seed=cfg.seed * 1_000_003 + solver.eval_count)
    solver.eval_count += 1
    scores = [r["success"] for r in res]
    order = sorted(range(len(cands)), key=lambda i: (scores[i], -borns[i]))[: cfg.leaderboard_size]
    order.sort(key=lambda i: borns[i])  # keep slots in age order (stable ids for state dicts)
    solver.leaderboard = [{"score": scores[i], "born": borns[i]} for i in order]
    solver._lb_modules = [cands[i] for i in order]
    draw_adversaries(solver, torch.arange(cfg.n_envs))
    return {
        "success_vs_current": scores[-1],
        "success_vs_leaderboard_min": min(scores),
        # the deterministic robot's other outcomes against the current adversary: a hovering
        # or waiting mean shows up as timeouts
        "failure_vs_current": res[-1]["failure"],
        "timeout_vs_current": res[-1]["timeout"],
        "success_vs_leaderboard_mean": sum(scores) / len(scores),
        "leaderboard": [(m["born"], round(m["score"], 4)) for m in solver.leaderboard],
    }


def robot_candidates(solver: Any) -> list[tuple[int, SquashedGaussianActor]]:
    """(gradient step, robot actor) for every kept snapshot and then the current robot, oldest first."""
    kept = [(m["born"], m["actor"]) for m in solver.robot_snapshots if m["born"] != solver.grad_steps]
    return kept + [(solver.grad_steps, solver.robot)]


def average_robot(solver: Any, k: int) -> tuple[dict, SquashedGaussianActor]:
    """The weight average of the last ``k`` robot candidates (the latest snapshots and the current
    robot) and its record; the solver itself is not changed."""
    cands = robot_candidates(solver)
    if not 2 <= k <= len(cands):
        raise ValueError(
            f"averaging {k} robots needs at least {k} candidates; this run has {len(cands)} "
            "(train with --set average_robot=K to keep one per alternating cycle)"
        )
    last = cands[-k:]
    average = cast(SquashedGaussianActor, average_weights([a for _, a in last]))  # a copy of the first's class
    return {"k": k, "averaged_borns": [b for b, _ in last]}, average
