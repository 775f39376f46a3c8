"""Does a candidate scene hold a contest for SLIDE to win? The gate of issue 27, measured before any
policy of the scene trains (registered in experiments/writeups/scene_choice_plan.md).

  G1: NoSafety's collision rate against the influenceable human (and the stubborn one, which must be higher);
  G2: at t = 1.5 s (or the trial's end if earlier) the human's likeliest robot goal is the object the
      robot ends at, over the trials NoSafety completes and over those the straight-line reacher completes;
  G3: a direct reach (the straight-line reacher) against an intercepting human (its own law toward the
      robot's end effector) whose torque is projected into the full box, against one projected into
      the CBP's inferred bound (SLIDE's game: conditioned on the nominal plan).

    python experiments/contested_gate.py --scenes contested,contested-18,contested-short-lead --out DIR
    python experiments/contested_gate.py --scenes contested --g3 --predictors runs/contested/predictors --out DIR
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from comparisons.evaluate import Trials, run_closed_loop, scene_margins
from safefilters.computed_torque import torch_computed_torque
from slide.config import scene_config
from slide.nominal import NominalController
from slide.reachers import StraightLineReacher
from slide.rollout import rollout
from slide.scene import Scene

CHECK_S = 1.5  # G2's time


def reading_at(scene: Scene, out, check_s: float = CHECK_S) -> dict:
    """G2 on one recorded rollout: over completed trials, how often the human's likeliest robot goal at
    `check_s` (or at the end if earlier) is the object the robot ends at."""
    tr = out.trajectory
    idx = np.arange(len(out.end_step))
    k = np.minimum(int(round(check_s / scene.config.dt)), out.end_step)
    likeliest = tr["human_belief"][idx, k].argmax(-1)
    x_end = torch.as_tensor(tr["state"][idx, out.end_step])
    ended_at = scene.object_distances(scene.robot.points(x_end[:, :4])[2]).argmin(1).numpy()
    done = out.completion
    return {
        "completed": int(done.sum()),
        "reads_it": float((likeliest == ended_at)[done].mean()) if done.any() else float("nan"),
    }


def g1_g2(name: str, trials: int, seed: int) -> dict:
    scene = Scene(scene_config(name))
    batch = Trials.sample(scene, trials, seed)
    res = {}
    for kind in ("influenceable", "stubborn"):
        out = run_closed_loop(
            scene, NominalController(scene), kind, batch, record=kind == "influenceable", progress=False
        )
        res[f"nosafety_{kind}"] = out.summary(scene.config.dt)
        if kind == "influenceable":
            res["nosafety_reading"] = reading_at(scene, out)
            res["nosafety_switch_rate"] = float(out.human_switches.mean())
    out = run_closed_loop(scene, StraightLineReacher(scene), "influenceable", batch, record=True, progress=False)
    res["straight_line_influenceable"] = out.summary(scene.config.dt)
    res["straight_line_reading"] = reading_at(scene, out)
    res["straight_line_switch_rate"] = float(out.human_switches.mean())
    c1 = res["nosafety_influenceable"]["collision_rate"]
    res["G1"] = bool(0.20 <= c1 <= 0.35 and res["nosafety_stubborn"]["collision_rate"] > c1)
    res["G2"] = bool(res["nosafety_reading"]["reads_it"] >= 0.9 and res["straight_line_reading"]["reads_it"] >= 0.9)
    return res


@torch.no_grad()
def intercept_collisions(scene: Scene, batch: Trials, box=None, restrict=None) -> dict:
    """The straight-line reacher against a human driving its end effector at the robot's, its torque
    clipped to its full box or (box = a BeliefGame) to the game's inferred bound at each step.

    `restrict(x, u_robot, u_human, active) -> u_human`, if given, replaces the clipped torque by one
    of another admissible set (a bound that is not a box, e.g. a position tube), after `box`."""
    from slide.deploy import GameTracker

    c = scene.config
    robot = StraightLineReacher(scene)
    tracker = GameTracker(box) if box is not None else None
    full = torch.as_tensor(c.human.torque_high, dtype=torch.float64)

    def step(k: int, x: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        u_r = torch.as_tensor(robot(x.numpy()))
        ee_r = scene.robot.points(x[:, :4])[2]
        u_h = torch_computed_torque(c.human, c.human_model.gains, x[:, 4:], ee_r).clamp(-full, full)
        if tracker is not None:
            tracker.update(x)
            lo, hi = tracker.adversary_box()
            u_h = torch.minimum(torch.maximum(u_h, lo.double()), hi.double())
        if restrict is not None:
            u_h = restrict(x, u_r, u_h, active)
        return scene.step(x, u_r, u_h)

    ep, _ = rollout(batch.states.clone(), c.steps, step, scene_margins(scene))
    hit, reached = ep.collision, ep.completion
    return {"collision_rate": float(hit.double().mean()), "completion_rate": float(reached.double().mean())}


def g3(name: str, trials: int, seed: int, predictors: str, bound_steps: int | None = None) -> dict:
    from dataclasses import replace

    from slide.belief_games import BeliefGame
    from slide.predictors import BehaviorPredictor

    scene = Scene(scene_config(name))
    batch = Trials.sample(scene, trials, seed)
    game = BeliefGame.for_method("slide", predictors, scene_config=scene.config)
    if bound_steps is not None:  # the same weights, the bound over fewer predicted steps
        p = game.predictor
        q = BehaviorPredictor(replace(p.config, bound_steps=bound_steps))
        q.load_state_dict(p.state_dict())
        game = BeliefGame(q.eval(), scene.config)
    res = {"full_box": intercept_collisions(scene, batch), "cbp_bound": intercept_collisions(scene, batch, game)}
    res["G3"] = g3_passes(res["full_box"]["collision_rate"], res["cbp_bound"]["collision_rate"])
    return res


def g3_passes(full_box_rate: float, bounded_rate: float) -> bool:
    """G3's registered rule: the whole box collides in at least twice as many trials as the bound, and
    in at least 10 points more."""
    return bool(full_box_rate >= 2 * bounded_rate and full_box_rate - bounded_rate >= 0.10)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="contested,contested-18,contested-short-lead")
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--g3", action="store_true", help="run G3 (needs --predictors) instead of G1 and G2")
    ap.add_argument("--predictors", default=None, help="the scene's predictors folder (marginal.pt, cbp.pt)")
    ap.add_argument(
        "--bound-steps",
        type=int,
        default=None,
        help="with --g3: the CBP's bound over this many predicted steps (1: the next step only)",
    )
    ap.add_argument("--out", default=None, help="folder for the JSON record")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    args = sys.argv[1:] if argv is None else argv  # the command line as run, from a shell or from a caller
    record = {"command": "python experiments/contested_gate.py " + " ".join(args), "results": {}}
    t0 = time.perf_counter()
    for name in a.scenes.split(","):
        if a.g3:
            if not a.predictors:
                raise SystemExit("--g3 needs --predictors DIR (the scene's trained predictors)")
            r = g3(name, a.trials, a.seed, a.predictors, a.bound_steps)
        else:
            r = g1_g2(name, a.trials, a.seed)
        record["results"][name] = r
        print(name, json.dumps(r, indent=1))
    record["wall_time_s"] = round(time.perf_counter() - t0, 1)
    if a.out:
        Path(a.out).mkdir(parents=True, exist_ok=True)
        path = Path(a.out) / ("g3.json" if a.g3 else "g1_g2.json")
        path.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {path}")
    return record


if __name__ == "__main__":
    main()
