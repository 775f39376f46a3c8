"""Is rushing the robust play? Robot strategies against the shipped Robust-RA's learned adversary.

Plays the learned robot, and NoSafety's reach after holding still for T seconds, against the
learned worst-case human (the adversary, in the human's full box) from the evaluation's start
states, and prints the fractions that reach, fail (collide) and time out. If waiting loses more
often than rushing, a cautious, slower Robust-RA (the paper's 2.6 s) has nothing to gain here.

    python experiments/wait_then_go_check.py [--trials 512] [--seed 5]
    python experiments/wait_then_go_check.py --scene capable-human --policy-dir runs/ch/robust-ra
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from safefilters.computed_torque import torch_computed_torque
from slide.config import DEFAULT_SCENE, SCENES, scene_config
from slide.nominal import NominalController
from slide.policy_io import load_policy
from slide.scene import STATE_DIM


def rollout(solver, game, robot, n: int, seed: int) -> tuple[float, float, float]:
    """Fractions (reach, fail, timeout) of `robot(state, obs, t)` against the learned adversary."""
    s = game.scene.sample_initial_states(n, torch.Generator().manual_seed(seed))  # as in the tables
    out = torch.zeros(n, dtype=torch.long)  # 0 running, 1 reached, 2 failed
    for t in range(game.max_steps + 1):
        l, g = game.target_margin(s), game.failure_margin(s)
        live = out == 0
        out[live & (g > 0)] = 2
        out[live & (g <= 0) & (l <= 0)] = 1
        if not (out == 0).any():
            break
        obs = game.observe(s).float()
        with torch.no_grad():
            u_a = solver.adversary_policy(obs, *game.adversary_box(s))
            u_r = torch.as_tensor(robot(s, obs, t), dtype=s.dtype)
        s = game.step(s, u_r, u_a.to(s.dtype))
    return tuple((out == k).float().mean().item() for k in (1, 2, 0))


def wait_then_go(game, wait_s: float):
    """NoSafety's reach after braking to a hold for `wait_s` seconds."""
    nominal, dt = NominalController(game.scene), game.scene.config.dt

    def robot(s, obs, t):
        x = s[:, :STATE_DIM].numpy()
        hi = game.scene.config.robot.torque_limit
        return np.clip(-8.0 * x[:, 2:4], -np.asarray(hi), hi) if t * dt < wait_s else nominal(x)

    return robot


def retreat_then_go(game, wait_s: float, point=(0.0, 0.1)):
    """NoSafety's reach after `wait_s` seconds of heading its end effector to `point`, beside the
    robot's base and out of the human's static reach (its base is 0.9-1.05 m away, its arm 0.7 m long)."""
    nominal, c = NominalController(game.scene), game.scene.config
    target = torch.tensor([point], dtype=torch.float64)

    def robot(s, obs, t):
        if t * c.dt >= wait_s:
            return nominal(s[:, :STATE_DIM].numpy())
        xr = s[:, :4].double()
        return torch_computed_torque(c.robot, c.robot_gains, xr, target.expand(len(xr), -1)).numpy()

    return robot


def main(argv: list[str] | None = None) -> dict[str, tuple[float, float, float]]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=512)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--waits", default="0,0.5,1,2,4", help="comma-separated hold times (s)")
    ap.add_argument("--scene", default=DEFAULT_SCENE, help=" | ".join(SCENES))
    ap.add_argument("--policy-dir", default=None, help="a Robust-RA trained on that scene (default: the shipped one)")
    args = ap.parse_args(argv)
    solver, game = load_policy("robust-ra", args.policy_dir, scene_config(args.scene))
    results = {
        "learned Robust-RA robot": rollout(
            solver, game, lambda s, obs, t: solver.robot_policy(obs), args.trials, args.seed
        )
    }
    waits = [float(v) for v in args.waits.split(",")]
    for w in waits:
        results[f"wait {w} s then nominal"] = rollout(solver, game, wait_then_go(game, w), args.trials, args.seed)
    for w in (w for w in waits if w > 0):
        results[f"retreat {w} s then nominal"] = rollout(solver, game, retreat_then_go(game, w), args.trials, args.seed)
    print("robot strategy vs learned adversary: reach / fail / timeout")
    for name, r in results.items():
        print(f"{name:<26} {r[0]:.3f} / {r[1]:.3f} / {r[2]:.3f}")
    return results


if __name__ == "__main__":
    main(sys.argv[1:])
