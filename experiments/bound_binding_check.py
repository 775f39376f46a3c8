"""Does the inferred control bound restrict what the human can do? A diagnostic for issue 6.

Marginal-RA and SLIDE differ from Robust-RA only in the adversary's admissible torque box: the
predictor's inferred bound instead of the human's full torque box (±10 N·m in the default scene). This script takes the states of
NoSafety trials against the influenceable human, asks each predictor for its bound there (as the
belief games do), and measures how much of the human's 1 s reach the bound removes: the area of
the joint-space box spanned by the joint angles reached under 9 constant torques (the box's
corners, edge midpoints and centre), inferred box over full box. It does so with the scene's own
arms and, for comparison, with the same arms without any joint speed limit (the paper's purely
torque-bounded dynamics; on the viscous scene, which has no speed limit, the two agree).

    python experiments/bound_binding_check.py --trials 200 --seed 1 --out experiments/writeups/bound_binding.md

`--scene viscous --predictors paper_results/checkpoints/viscous/predictors` measures the viscous
scene with its own predictors (experiments/writeups/bound_binding_viscous.md).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from comparisons.evaluate import Trials, run_closed_loop
from comparisons.methods import build
from safefilters.arm_torch import TorchArm
from slide.belief_games import BeliefGame
from slide.config import DEFAULT_SCENE, SCENES, scene_config
from slide.paths import predictors_dir
from slide.scene import Scene

HORIZON_STEPS = 10  # 1 s, the predictor's horizon


def box_actions(lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """(B, 9, 2): corners, edge midpoints and centre of each row's box."""
    fr = torch.tensor([0.0, 0.5, 1.0], dtype=lo.dtype)
    a, b = torch.meshgrid(fr, fr, indexing="ij")
    f = torch.stack([a.flatten(), b.flatten()], -1)  # (9, 2)
    return lo[:, None] + f[None] * (hi - lo)[:, None]


def joint_reach(arm: TorchArm, x_h: torch.Tensor, actions: torch.Tensor, dt: float, substeps: int) -> np.ndarray:
    """Per state, the area (rad²) of the joint-space box spanned by the joint angles reached after
    holding each action for 1 s: how far each joint can be moved either way within the bound."""
    b, k, _ = actions.shape
    x = x_h[:, None].expand(b, k, 4).reshape(b * k, 4)
    u = actions.reshape(b * k, 2)
    for _ in range(HORIZON_STEPS):
        x = arm.step(x, u, dt, substeps)
    q = x[:, :2].reshape(b, k, 2)
    return (q.amax(1) - q.amin(1)).prod(-1).numpy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--every", type=int, default=5, help="sample a state every this many control steps")
    ap.add_argument("--out", default=None, help="also write the report (Markdown) here")
    ap.add_argument("--scene", default=DEFAULT_SCENE, help=" | ".join(SCENES))
    ap.add_argument(
        "--predictors", default=str(predictors_dir()), help="folder with marginal.pt and cbp.pt for that scene"
    )
    args = ap.parse_args()
    lines: list[str] = []

    def say(text: str = "") -> None:
        print(text)
        lines.append(text)

    torch.set_num_threads(1)

    scene = Scene(scene_config(args.scene))
    c = scene.config
    trials = Trials.sample(scene, args.trials, args.seed)
    out = run_closed_loop(scene, build("nosafety", scene), "influenceable", trials, record=True, progress=False)
    traj = torch.as_tensor(out.trajectory["state"])  # (B, T+1, 8)
    full_lo, full_hi = scene.human_low[None], scene.human_high[None]
    arms = {f"{args.scene} (the scene)": TorchArm(c.human)}
    if c.human.max_joint_speed is not None:
        arms["unlimited (paper-style)"] = TorchArm(replace(c.human, max_joint_speed=None))
    s = out.summary(c.dt)
    say(
        f"Scene `{args.scene}`: {args.trials} NoSafety trials vs the influenceable human, seed {args.seed} "
        f"({100 * s['collision_rate']:.1f}% collisions, {s['completion_time_mean']:.2f} s); "
        f"states every {args.every} steps while the trial runs"
    )
    for method in ("marginal-ra", "slide"):
        game = BeliefGame.for_method(method, args.predictors, scene_config=c)
        state, xs, los, his = None, [], [], []
        for t in range(traj.shape[1] - 1):
            state = game.track(state, traj[:, t])
            if t % args.every == 0:
                alive = torch.as_tensor(out.end_step > t)
                lo, hi = game.adversary_box(state)
                xs.append(traj[alive, t]), los.append(lo[alive].double()), his.append(hi[alive].double())
        x, lo, hi = torch.cat(xs), torch.cat(los), torch.cat(his)
        zero_in = ((lo <= 0) & (hi >= 0)).all(1).double().mean().item()
        width = (hi - lo).mean(0).tolist()
        say()
        say(
            f"{method}: {len(x)} states; mean bound width [{width[0]:.1f}, {width[1]:.1f}] N·m of {2 * c.human.torque_limit[0]:g}; "
            f"zero torque inside the bound on both joints: {100 * zero_in:.1f}%"
        )
        for name, arm in arms.items():
            a_in = joint_reach(arm, x[:, 4:], box_actions(lo, hi), c.dt, c.substeps)
            a_full = joint_reach(
                arm, x[:, 4:], box_actions(full_lo.expand_as(lo), full_hi.expand_as(hi)), c.dt, c.substeps
            )
            ok = a_full > 1e-9
            ratio = a_in[ok] / a_full[ok]
            say(
                f"- {name:26s} 1 s joint reach, inferred / full box: median {np.median(ratio):.2f}, "
                f"mean {ratio.mean():.2f} (full box: {np.median(a_full):.2f} rad² median)"
            )
    if args.out:
        from slide.io import atomic_write_text, git_commit

        head = [
            "# Does the inferred bound restrict the human? (issue 6 diagnostic)",
            "",
            f"Produced by `python {' '.join(sys.argv)}` at commit `{git_commit()}`.",
            "",
        ]
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(args.out), "\n".join(head + lines) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
