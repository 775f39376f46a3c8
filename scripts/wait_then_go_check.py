"""Is rushing the robust play? Robot strategies against the shipped Robust-RA's learned adversary.

Plays the learned robot, and NoSafety's reach after holding still for T seconds, against the
learned worst-case human (the adversary, in the human's full box) from the evaluation's start
states, and prints the fractions that reach, fail (collide) and time out. If waiting loses more
often than rushing, a cautious, slower Robust-RA (the paper's 2.6 s) has nothing to gain here.

    python scripts/wait_then_go_check.py [--trials 512] [--seed 5]
"""
import argparse
import numpy as np, torch
from slide.train_policy import load_policy
from slide.nominal import NominalController
from slide.scene import STATE_DIM
solver, game = load_policy("robust-ra")
nominal = NominalController(game.scene)
ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--trials", type=int, default=512)
ap.add_argument("--seed", type=int, default=5)
args = ap.parse_args()
n = args.trials
def rollout(robot, seed=args.seed):
    s = game.scene.sample_initial_states(n, torch.Generator().manual_seed(seed))  # as in the tables
    out = torch.zeros(n, dtype=torch.long)  # 0 running, 1 reach, 2 fail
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
            u_r = robot(s, obs, t)
        s = game.step(s, torch.as_tensor(u_r, dtype=s.dtype), u_a.to(s.dtype))
    return [(out == k).float().mean().item() for k in (1, 2, 0)]
def learned(s, obs, t):
    return solver.robot_policy(obs)
def wait_then_go(T):
    def f(s, obs, t):
        x = s[:, :STATE_DIM].numpy()
        u = nominal(x)
        if t * game.scene.config.dt < T:
            u = np.clip(-8.0 * x[:, 2:4], -20, 20)  # brake and hold
        return u
    return f
print("robot strategy vs learned adversary: reach / fail / timeout")
print("learned Robust-RA robot", rollout(learned))
for T in (0.0, 0.5, 1.0, 2.0, 4.0):
    print(f"wait {T} s then nominal", rollout(wait_then_go(T)))
