"""Paired deterministic rollouts, the adversary leaderboard, and the robot's weight average.

After each adversary block of the alternating phase the current adversary joins a leaderboard of
the strongest past adversaries (lowest robot success in paired deterministic rollouts from the
same start states), and the robot's environments then play the current adversary or a member.
The robot is also kept at the start of each alternating cycle so that the export may deploy the
weight average of the last K (`SolverConfig.average_robot`). Each function takes the training
state whose networks it uses (and the config and game where it needs them); none changes
training's random streams except through the draws it documents.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import cast

import torch

from ..rollout import rollout
from .config import SolverConfig
from .game import ReachAvoidGame
from .networks import SquashedGaussianActor, average_weights, to_box
from .state import TrainState

__all__ = ["evaluate", "update_leaderboard", "draw_adversaries", "robot_candidates", "average_robot"]


@torch.no_grad()
def evaluate(
    state: TrainState,
    game: ReachAvoidGame | None,
    cfg: SolverConfig,
    adversaries: Sequence[SquashedGaussianActor | None],
    n_envs: int | None = None,
    steps: int | None = None,
    seed: int = 0,
    robot: SquashedGaussianActor | None = None,
) -> list[dict]:
    """Paired deterministic rollouts of the robot (default: the state's) vs each adversary (None =
    uniform random), all from the same start states. Per adversary, the fractions of episodes that
    succeed (reach the target before any failure), fail, or time out."""
    robot = state.robot if robot is None else robot
    if game is None:
        raise ValueError("evaluate() needs a game; pass game= to load()")
    sp, k = state.spaces, len(adversaries)
    dev = sp.device
    n = int(n_envs or cfg.eval_envs)
    steps = int(steps or cfg.eval_steps or game.max_steps)
    gen = torch.Generator().manual_seed(seed)
    rand = torch.Generator(device=dev).manual_seed(seed + 1)

    def step(_: int, s: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        obs = game.observe(s).to(dev, torch.float32)
        lo, hi = [t.to(dev, torch.float32) for t in game.adversary_box(s)]
        u_r = to_box(robot.deterministic(obs), sp.robot_low, sp.robot_high)
        a = torch.empty(n * k, sp.adv_dim, device=dev)
        for i, adv in enumerate(adversaries):
            sl = slice(i * n, (i + 1) * n)
            a[sl] = (
                (2 * torch.rand(n, sp.adv_dim, generator=rand, device=dev) - 1)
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


def draw_adversaries(state: TrainState, cfg: SolverConfig, rows: torch.Tensor) -> None:
    """Assign each env in ``rows`` the current adversary (-1) or a leaderboard member (draws from
    the training rng: a softmax on strength for the member, then a coin for the current one)."""
    envs, dev = state.training_envs(), state.spaces.device
    n = int(rows.numel())
    if n == 0:
        return
    if not state.leaderboard:
        envs.adv[rows] = -1
        return
    strength = torch.tensor([1.0 - m["score"] for m in state.leaderboard], device=dev)
    probs = torch.softmax(cfg.leaderboard_temperature * strength, 0)
    member = torch.multinomial(probs, n, replacement=True, generator=envs.rng)
    use_cur = torch.rand(n, generator=envs.rng, device=dev) < cfg.p_current_adversary
    envs.adv[rows] = torch.where(use_cur, torch.full_like(member, -1), member)


def update_leaderboard(state: TrainState, game: ReachAvoidGame | None, cfg: SolverConfig) -> dict:
    """Score the current adversary and every member against the current robot; keep the strongest
    (ties: the older); redraw every environment's adversary. Returns the log fields."""
    snap = copy.deepcopy(state.adversary).requires_grad_(False)
    cands = state.lb_modules + [snap]
    borns = [m["born"] for m in state.leaderboard] + [state.grad_steps]
    res = evaluate(state, game, cfg, cands, seed=cfg.seed * 1_000_003 + state.eval_count)
    state.eval_count += 1
    scores = [r["success"] for r in res]
    order = sorted(range(len(cands)), key=lambda i: (scores[i], -borns[i]))[: cfg.leaderboard_size]
    order.sort(key=lambda i: borns[i])  # keep slots in age order (stable ids for state dicts)
    state.leaderboard = [{"score": scores[i], "born": borns[i]} for i in order]
    state.lb_modules = [cands[i] for i in order]
    draw_adversaries(state, cfg, torch.arange(cfg.n_envs))
    return {
        "success_vs_current": scores[-1],
        "success_vs_leaderboard_min": min(scores),
        # the deterministic robot's other outcomes against the current adversary: a hovering
        # or waiting mean shows up as timeouts
        "failure_vs_current": res[-1]["failure"],
        "timeout_vs_current": res[-1]["timeout"],
        "success_vs_leaderboard_mean": sum(scores) / len(scores),
        "leaderboard": [(m["born"], round(m["score"], 4)) for m in state.leaderboard],
    }


def robot_candidates(state: TrainState) -> list[tuple[int, SquashedGaussianActor]]:
    """(gradient step, robot actor) for every kept snapshot and then the current robot, oldest first."""
    kept = [(m["born"], m["actor"]) for m in state.robot_snapshots if m["born"] != state.grad_steps]
    return kept + [(state.grad_steps, state.robot)]


def average_robot(state: TrainState, k: int) -> tuple[dict, SquashedGaussianActor]:
    """The weight average of the last ``k`` robot candidates (the latest snapshots and the current
    robot) and its record; the state itself is not changed."""
    cands = robot_candidates(state)
    if not 2 <= k <= len(cands):
        raise ValueError(
            f"averaging {k} robots needs at least {k} candidates; this run has {len(cands)} "
            "(train with --set average_robot=K to keep one per alternating cycle)"
        )
    last = cands[-k:]
    average = cast(SquashedGaussianActor, average_weights([a for _, a in last]))  # a copy of the first's class
    return {"k": k, "averaged_borns": [b for b, _ in last]}, average
