"""Where does a belief policy wait for ever, and how tight were the two bounds there? (issue 6)

SLIDE should wait in fewer states than Marginal-RA because the CBP's bound is the tighter one. This
script rolls a policy out against a simulated human and, at every running step, asks both belief
games for their inferred bound on the *same* state (the two games share the game-state layout),
and the policy's own value V(x_e) there. Per outcome (completed, timed out, collided) it reports
each bound's mean width as a share of the human's whole box, the share of steps with V > 0 (where
the policy's own game calls the state lost), and where the robot was: its end effector's distance
to the closest object's target (l, m), the gap between the arms (m), its joint speed (rad/s); and
where the timed-out trials ended. If SLIDE times out where its bound is the tighter one, the
waiting comes from its training, not from what it was told about the human.

    python experiments/waiting_bounds_check.py --scene capable-human --policy-dir slide=runs/chq/slide \
        --policy-dir marginal-ra=runs/chq/marginal-ra --seed 1
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from comparisons.cli.predictors import scene_arg
from comparisons.evaluate import Trials, run_closed_loop
from slide.config import scene_config
from slide.deploy import policy_controller
from slide.humans import check_human_kind
from slide.policy_io import load_policy
from slide.scene import Scene

BELIEF_METHODS = ("marginal-ra", "slide")


def width_share(low: torch.Tensor, high: torch.Tensor, box_low: torch.Tensor, box_high: torch.Tensor) -> np.ndarray:
    """(B,) mean over joints of the bound's width over the whole box's width (1: no restriction)."""
    return ((high - low) / (box_high - box_low)).mean(dim=1).numpy()


def outcome_rows(collision: np.ndarray, completion: np.ndarray) -> dict[str, np.ndarray]:
    """(B,) bool per outcome; a trial that neither collided nor completed timed out."""
    return {"completed": completion, "timed out": ~completion & ~collision, "collided": collision}


def per_outcome_means(values: np.ndarray, running: np.ndarray, rows: np.ndarray) -> float:
    """Mean of per-step `values` (T, B) over the running steps of the trials in `rows` (nan if none)."""
    mask = running & rows[None]
    return float(values[mask].mean()) if mask.any() else float("nan")


def measure(method: str, scene: Scene, trials: Trials, human: str, dirs: dict[str, str | None]) -> dict:
    """Roll `method` out; per outcome, both bounds' width shares, the share of steps with V > 0 and
    where the robot was; for the timed-out trials, where they ended."""
    games = {m: load_policy(m, dirs.get(m), scene.config) for m in BELIEF_METHODS}
    solver, game = games[method]
    controller = policy_controller(solver, game)
    box_low, box_high = scene.human_low.float(), scene.human_high.float()
    steps: dict[str, list[np.ndarray]] = {
        "running": [],
        "lost": [],
        "l": [],
        "gap": [],
        "speed": [],
        **{m: [] for m in BELIEF_METHODS},
    }

    @torch.no_grad()
    def on_step(k, x, u_robot, u_human, active):
        state = controller.game_state  # the state the policy acted on at this step
        for m, (_, g) in games.items():
            steps[m].append(width_share(*g.adversary_box(state), box_low, box_high))
        lo, hi = game.adversary_box(state)
        steps["lost"].append((solver.state_value(game.observe(state), lo, hi) > 0).numpy())
        steps["running"].append(active.numpy())
        steps["l"].append(scene.target_margin(x).numpy())
        steps["gap"].append(scene.min_capsule_distance(x).numpy())
        steps["speed"].append(x[:, 2:4].norm(dim=1).numpy())  # |q̇_R|

    out = run_closed_loop(scene, controller, human, trials, record=True, progress=False, on_step=on_step)
    arr = {k: np.stack(v) for k, v in steps.items()}
    outcomes = outcome_rows(out.collision, out.completion)
    res = {}
    for name, rows in outcomes.items():
        res[name] = {
            "trials": int(rows.sum()),
            **{f"{m} width": per_outcome_means(arr[m], arr["running"], rows) for m in BELIEF_METHODS},
            "V > 0": per_outcome_means(arr["lost"].astype(float), arr["running"], rows),
            **{k: per_outcome_means(arr[k], arr["running"], rows) for k in ("l", "gap", "speed")},
        }
    timed_out = outcomes["timed out"]
    res["timed out"]["at the end"] = end_of_episode(
        scene, out.trajectory["state"][timed_out, -1], out.trajectory["human_goal"][timed_out, -1]
    )
    return res


def end_of_episode(scene: Scene, x: np.ndarray, human_goal: np.ndarray) -> dict[str, float]:
    """Where timed-out trials ended: medians of the robot's distance to its nearest object and of the
    human's hand to that object, and how often that object is the human's goal (nan if none)."""
    if len(x) == 0:
        return {"robot_to_object": float("nan"), "hand_to_object": float("nan"), "object_is_humans_goal": float("nan")}
    robot_ee, hand = scene.end_effectors(torch.as_tensor(x))
    nearest = scene.object_distances(robot_ee).argmin(dim=1)
    rows = torch.arange(len(x))
    return {
        "robot_to_object": float(scene.object_distances(robot_ee)[rows, nearest].median()),
        "hand_to_object": float(scene.object_distances(hand)[rows, nearest].median()),
        "object_is_humans_goal": float((nearest.numpy() == human_goal).mean()),
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="marginal-ra,slide", help="belief policies to roll out")
    ap.add_argument("--human", default="influenceable")
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--policy-dir",
        action="append",
        default=[],
        metavar="METHOD=DIR",
        help="checkpoint folders of both belief methods (default: the shipped ones)",
    )
    scene_arg(ap)
    args = ap.parse_args(argv)
    check_human_kind(args.human)
    dirs = dict(d.split("=", 1) for d in args.policy_dir)
    methods = args.methods.split(",")
    for m in methods:
        if m not in BELIEF_METHODS:
            raise ValueError(f"unknown belief method {m!r}; choose from {', '.join(BELIEF_METHODS)}")
    torch.set_num_threads(1)
    scene = Scene(scene_config(args.scene))
    trials = Trials.sample(scene, args.trials, args.seed)
    print(
        f"{args.trials} trials vs the {args.human} human, seed {args.seed}, scene {args.scene}; "
        "widths are shares of the human's whole box, means over running steps"
    )
    print(
        "| Policy | Outcome | Trials | Marginal bound width | CBP bound width | Steps with V > 0 | "
        "l (m) | Arm gap (m) | Robot joint speed (rad/s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    results = {}
    for m in methods:
        results[m] = measure(m, scene, trials, args.human, dirs)
        for name, r in results[m].items():
            print(
                f"| {m} | {name} | {r['trials']} | {r['marginal-ra width']:.2f} | {r['slide width']:.2f} | "
                f"{100 * r['V > 0']:.0f}% | {r['l']:.2f} | {r['gap']:.2f} | {r['speed']:.2f} |"
            )
    for m in methods:
        e = results[m]["timed out"]["at the end"]
        print(
            f"{m}, timed-out trials at 15 s (medians): robot {e['robot_to_object']:.3f} m from its nearest object "
            f"(target radius {scene.config.target_radius} m), the human's hand {e['hand_to_object']:.2f} m from it; "
            f"that object is the human's goal in {100 * e['object_is_humans_goal']:.0f}%"
        )
    return results


if __name__ == "__main__":
    main()
