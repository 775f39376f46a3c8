"""Does a trained policy's mean hover where its own samples would finish? (issue 6)

SAC's critic bootstraps on a *sample* of the robot's actor, so it values the noisy behaviour policy;
the deployed policy is the actor's mean. Where the noise alone would walk the arm into a target, every
torque looks like a reach to the critic and the mean may hover next to the target until the time
limit. This script rolls each policy out twice on the same trials, with its mean and with sampled
actions (a fixed generator), and, at the states where the mean's trials timed out, asks the critic for
Q over a grid of robot torques (the trained adversary's reply fixed): how much the best and worst
torques differ (a flat critic gives the actor nothing to follow), and how far the actor's own torque
is from the grid's best. With --greedy it also rolls out the critic's own choice (the lowest Q over
the grid and the actor's torque, the adversary's reply fixed): where that finishes and the mean
hovers, the critic knows the way and the actor has not found it.

    python experiments/sampled_actions_check.py --scene capable-human-14 --policy-dir slide=runs/ch14q/slide
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from comparisons.cli.predictors import scene_arg
from comparisons.evaluate import Trials, run_closed_loop
from slide.config import scene_config
from slide.deploy import GameTracker, PolicyController, Tracking, policy_controller
from slide.humans import check_human_kind
from slide.policy_io import POLICY_METHODS, check_method, load_policy
from slide.reach_avoid import ReachAvoidSolver
from slide.scene import Scene


class SampledPolicyController(PolicyController):
    """The policy with its actor's samples instead of its mean (a diagnostic, never deployed)."""

    def __init__(self, solver: ReachAvoidSolver, tracker: GameTracker, seed: int) -> None:
        super().__init__(solver, tracker)
        self.generator = torch.Generator().manual_seed(seed)

    def __call__(self, state) -> np.ndarray:
        self.tracker.require(state)
        obs = self.tracker.observation()
        return self.solver.robot_policy(obs, deterministic=False, generator=self.generator).double().numpy()


class CriticGreedyController(PolicyController):
    """The torque of lowest Q over a grid and the actor's own, against the trained adversary's reply
    in the game's box (a diagnostic, never deployed: it asks whether the critic knows a better torque)."""

    def __init__(self, solver: ReachAvoidSolver, tracker: GameTracker, points: int = 9) -> None:
        super().__init__(solver, tracker)
        self.grid = torque_grid(solver.robot_low, solver.robot_high, points)

    @torch.no_grad()
    def __call__(self, state) -> np.ndarray:
        self.tracker.require(state)
        obs = self.tracker.observation()
        return (
            greedy_torque(self.solver, obs, self.solver.adversary_policy(obs, *self.tracker.adversary_box()), self.grid)
            .double()
            .numpy()
        )


@torch.no_grad()
def greedy_torque(solver: ReachAvoidSolver, obs: torch.Tensor, u_adv: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """Per row, the candidate (grid rows and the actor's torque) of lowest Q(obs, u, u_adv)."""
    cands = torch.cat([grid.expand(len(obs), -1, -1), solver.robot_policy(obs)[:, None]], 1)  # (B, G+1, 2)
    g = cands.shape[1]
    q = solver.value(
        obs.repeat_interleave(g, 0), cands.reshape(-1, cands.shape[-1]), u_adv.repeat_interleave(g, 0)
    ).reshape(len(obs), g)
    return cands[torch.arange(len(obs)), q.argmin(1)]


def torque_grid(low: torch.Tensor, high: torch.Tensor, points: int) -> torch.Tensor:
    """(points², 2) robot torques on an evenly spaced grid over the box, corners included."""
    axes = [torch.linspace(float(lo), float(hi), points) for lo, hi in zip(low, high)]
    return torch.cartesian_prod(*axes)


@torch.no_grad()
def critic_spread(solver: ReachAvoidSolver, game, state: torch.Tensor, points: int = 9) -> dict[str, float]:
    """Medians over `state` rows: Q's range over the torque grid, Q at the actor's torque minus the
    grid's lowest Q (the robot minimises), and Q at the actor's torque itself, with the trained
    adversary's reply fixed. Where the mean hovers, hovering for ever is worth about l (> 0), so a
    Q at the actor's torque below that is a biased critic, not only a flat one."""
    if len(state) == 0:
        return {"q_range": float("nan"), "actor_minus_best": float("nan"), "q_actor": float("nan"), "l": float("nan")}
    obs = game.observe(state)
    u_adv = solver.adversary_policy(obs, *game.adversary_box(state))
    grid = torque_grid(solver.robot_low, solver.robot_high, points)
    q = torch.stack([solver.value(obs, u.expand(len(obs), -1), u_adv) for u in grid])  # (G, B)
    q_actor = solver.value(obs, solver.robot_policy(obs), u_adv)
    return {
        "q_range": float((q.max(0).values - q.min(0).values).median()),
        "actor_minus_best": float((q_actor - q.min(0).values).median()),
        "q_actor": float(q_actor.median()),
        "l": float(game.target_margin(state).median()),
    }


def measure(
    method: str,
    scene: Scene,
    trials: Trials,
    human: str,
    policy_dir: str | None,
    sample_seed: int,
    greedy: bool = False,
) -> dict[str, dict]:
    """Mean and sampled (and critic-greedy) rollouts' summaries; the critic's spread where the mean's
    trials timed out."""
    solver, game = load_policy(method, policy_dir, scene.config)
    res = {}

    def tracked(make):
        tracker = GameTracker(game)
        return Tracking(make(tracker), tracker)

    controllers = [
        ("mean", policy_controller(solver, game)),
        ("sampled", tracked(lambda t: SampledPolicyController(solver, t, sample_seed))),
    ]
    if greedy:
        controllers.append(("critic-greedy", tracked(lambda t: CriticGreedyController(solver, t))))
    for name, controller in controllers:
        out = run_closed_loop(scene, controller, human, trials, progress=False)
        res[name] = out.summary(scene.config.dt)
        if name == "mean":
            timed_out = torch.as_tensor(~out.collision & ~out.completion)
            res["critic at the mean's timeouts"] = {
                "trials": int(timed_out.sum()),
                **critic_spread(solver, game, controller.game_state[timed_out]),
            }
    return res


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="slide", help="comma-separated policy methods")
    ap.add_argument("--human", default="influenceable")
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1, help="the trials' seed")
    ap.add_argument("--sample-seed", type=int, default=0, help="the sampled actions' generator seed")
    ap.add_argument(
        "--policy-dir",
        action="append",
        default=[],
        metavar="METHOD=DIR",
        help="a method's checkpoint folder (default: the shipped one)",
    )
    ap.add_argument("--greedy", action="store_true", help="also roll out the critic's lowest-Q torque (a diagnostic)")
    scene_arg(ap)
    args = ap.parse_args(argv)
    check_human_kind(args.human)
    methods = [check_method(m) for m in args.methods.split(",")]
    dirs = dict(d.split("=", 1) for d in args.policy_dir)
    torch.set_num_threads(1)
    scene = Scene(scene_config(args.scene))
    trials = Trials.sample(scene, args.trials, args.seed)
    print(
        f"{args.trials} trials vs the {args.human} human, seed {args.seed}, scene {args.scene} "
        f"(policy methods: {', '.join(POLICY_METHODS)})"
    )
    print("| Policy | Actions | Collisions | Completions | Timeouts | Time (s) |")
    print("|---|---|---|---|---|---|")
    results = {m: measure(m, scene, trials, args.human, dirs.get(m), args.sample_seed, args.greedy) for m in methods}
    for m, r in results.items():
        for name in ("mean", "sampled", "critic-greedy")[: 3 if args.greedy else 2]:
            s = r[name]
            print(
                f"| {m} | {name} | {100 * s['collision_rate']:.1f}% | {100 * s['completion_rate']:.1f}% | "
                f"{100 * s['timeout_rate']:.1f}% | {s['completion_time_mean']:.2f} |"
            )
    for m, r in results.items():
        c = r["critic at the mean's timeouts"]
        if not c["trials"]:
            print(f"{m}: the mean timed out in none of the trials, so there is no stall to ask the critic about")
            continue
        print(
            f"{m}: at the last step of the mean's {c['trials']} timed-out trials (medians), l = {c['l']:.3f} m; "
            f"Q spans {c['q_range']:.3f} over the torque grid; the actor's torque is {c['actor_minus_best']:.3f} "
            f"above the grid's best, with Q = {c['q_actor']:.3f} there"
        )
    return results


if __name__ == "__main__":
    main()
