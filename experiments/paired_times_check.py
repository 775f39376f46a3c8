"""Is SLIDE faster than the other reach-avoid policies, trial by trial? A diagnostic for issue 6.

Every method of a `slide evaluate` table sees the same initial conditions and human noise, so
completion times pair up. On the trials every listed method completes, this prints each method's
median, 90th percentile, mean and longest time, how often it is at least 0.2 s behind the fastest
of them, and for each other method how often SLIDE (the first method) is faster and slower. Then,
on the trials each other method does not complete, how many the first completes and how fast:
the starts a mean over completed trials leaves out of the other's row.

    python experiments/paired_times_check.py --methods slide,robust-ra,marginal-ra --trials 1000 --seed 1
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from comparisons.evaluate import Trials, run_closed_loop
from comparisons.methods import DISPLAY, build, parse_methods, parse_policy_dirs
from slide.config import DEFAULT_SCENE, SCENES, scene_config
from slide.scene import Scene


def paired_times(end_steps: dict[str, np.ndarray], completions: dict[str, np.ndarray], dt: float) -> dict:
    """Completion times on the trials every method completes, and paired comparisons with the first."""
    both = np.logical_and.reduce(list(completions.values()))
    times = {m: end_steps[m][both] * dt for m in end_steps}
    fastest = np.minimum.reduce(list(times.values()))
    first = next(iter(times))
    rows = (
        {
            m: {
                "median": float(np.median(t)),
                "p90": float(np.percentile(t, 90)),
                "mean": float(t.mean()),
                "max": float(t.max()),
                "behind_fastest_0.2s": float(np.mean(t >= fastest + 0.2 - 1e-9)),
            }
            for m, t in times.items()
        }
        if both.any()
        else {}
    )
    versus = (
        {
            m: {
                "faster": float(np.mean(times[first] < t - 1e-9)),
                "slower": float(np.mean(times[first] > t + 1e-9)),
                "mean_difference_s": float((times[first] - t).mean()),
            }
            for m, t in times.items()
            if m != first
        }
        if both.any()
        else {}
    )
    missed = {}
    for m in end_steps:
        if m == first:
            continue
        left = ~completions[m]
        got = left & completions[first]
        missed[m] = {
            "trials": int(left.sum()),
            "first_completes": int(got.sum()),
            "first_mean_time_s": float(end_steps[first][got].mean() * dt) if got.any() else None,
        }
    return {
        "trials_all_complete": int(both.sum()),
        "methods": rows,
        "first": first,
        "versus": versus,
        "where_others_do_not_complete": missed,
    }


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--methods", default="slide,robust-ra,marginal-ra", help="the first is compared with the others")
    p.add_argument("--trials", type=int, default=1000)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--scene", default=DEFAULT_SCENE, help=" | ".join(SCENES))
    p.add_argument("--policy-dir", action="append", default=[], metavar="METHOD=DIR")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    scene = Scene(scene_config(a.scene))
    methods, dirs = parse_methods(a.methods), parse_policy_dirs(a.policy_dir)
    trials = Trials.sample(scene, a.trials, a.seed)
    steps, done = {}, {}
    for m in methods:
        out = run_closed_loop(scene, build(m, scene, dirs.get(m)), "influenceable", trials, progress=False)
        steps[m], done[m] = out.end_step, out.completion
    res = paired_times(steps, done, scene.config.dt)
    print(
        f"scene {a.scene}, seed {a.seed}: {res['trials_all_complete']} of {a.trials} trials completed by every method"
    )
    print("| Method | Median (s) | 90th pct (s) | Mean (s) | Longest (s) | >= 0.2 s behind the fastest |")
    print("|---|---|---|---|---|---|")
    for m, r in res["methods"].items():
        print(
            f"| {DISPLAY[m]} | {r['median']:.2f} | {r['p90']:.2f} | {r['mean']:.3f} | {r['max']:.1f} | "
            f"{100 * r['behind_fastest_0.2s']:.1f}% |"
        )
    for m, r in res["versus"].items():
        print(
            f"{DISPLAY[res['first']]} vs {DISPLAY[m]}: faster in {100 * r['faster']:.1f}%, slower in "
            f"{100 * r['slower']:.1f}%, mean difference {r['mean_difference_s']:+.3f} s"
        )
    for m, r in res["where_others_do_not_complete"].items():
        t = "" if r["first_mean_time_s"] is None else f" in {r['first_mean_time_s']:.2f} s on average"
        print(
            f"on the {r['trials']} trials {DISPLAY[m]} does not complete, {DISPLAY[res['first']]} completes "
            f"{r['first_completes']}{t}"
        )
    return res


if __name__ == "__main__":
    main()
