"""Does the deployed policy depend on which robot block training ends on? (issue 6)

A run trained with ``--average-robot K`` keeps its robot actor at the end of each robot block of the
alternating phase. This script rolls every snapshot and the final robot out against the simulated
human on the same trials (the export's predictors, game and scene; only the robot actor changes).
``--average K`` adds the parameter-wise mean of the last K candidates' weights (what
``--average-robot K`` exports). (Game-score selection and the weight EMA were measured, not adopted,
and removed; see experiments/writeups/headline_investigation.md.)

    python experiments/robot_snapshots_check.py --scene capable-human-14 --methods robust-ra \\
        --policy-dir robust-ra=runs/sel14/robust-ra --run-dir robust-ra=runs/sel14/run-robust-ra
"""

from __future__ import annotations

from pathlib import Path

from policy_checks import policy_check_setup

from comparisons.evaluate import Trials, run_closed_loop
from slide.deploy import policy_controller
from slide.policy_io import load_policy
from slide.reach_avoid import ReachAvoidSolver
from slide.scene import Scene


def snapshot_outcomes(
    method: str, scene: Scene, trials: Trials, human: str, policy_dir: str, run_dir: str, averages: tuple[int, ...] = ()
) -> list[dict]:
    """One row per robot candidate of the run (its snapshots, then the final robot; then, per K in
    `averages`, the weight average of the last K): its closed-loop summary."""
    solver, game = load_policy(method, policy_dir, scene.config)
    ckpt = Path(run_dir) / "checkpoint.pt"
    run = ReachAvoidSolver.load(ckpt)
    if not run.robot_snapshots:
        raise ValueError(f"{ckpt} holds no robot snapshots: train it with `slide train-policy --average-robot 3`")
    cands = run.robot_candidates() + [(f"mean of last {k}", run.average_robot_snapshots(k)[1]) for k in averages]
    rows = []
    for born, actor in cands:
        solver.robot = actor  # the export's game, critic and adversary; this candidate's robot
        out = run_closed_loop(scene, policy_controller(solver, game), human, trials, progress=False)
        rows.append({"born": born, **out.summary(scene.config.dt)})
    return rows


def _extra_args(ap) -> None:
    ap.add_argument("--run-dir", action="append", default=[], metavar="METHOD=DIR", help="the run with the snapshots")
    ap.add_argument(
        "--average", default="", metavar="K[,K...]", help="also the weight average of the last K candidates"
    )


def main(argv: list[str] | None = None) -> dict[str, list[dict]]:
    check = policy_check_setup(__doc__.splitlines()[0], argv, extra=_extra_args)
    runs = dict(d.split("=", 1) for d in check.args.run_dir)
    missing = [m for m in check.methods if m not in runs or m not in check.policy_dirs]
    if missing:
        raise SystemExit(f"give --policy-dir and --run-dir for {', '.join(missing)}")
    print("| Policy | Robot at step | Collisions | Completions | Timeouts | Time (s) |")
    print("|---|---|---|---|---|---|")
    averages = tuple(int(k) for k in check.args.average.split(",") if k)
    results = {}
    for m in check.methods:
        results[m] = snapshot_outcomes(
            m, check.scene, check.trials, check.args.human, check.policy_dirs[m], runs[m], averages
        )
        for r in results[m]:
            print(
                f"| {m} | {r['born']} | "
                f"{100 * r['collision_rate']:.1f}% | {100 * r['completion_rate']:.1f}% | "
                f"{100 * r['timeout_rate']:.1f}% | {r['completion_time_mean']:.2f} |"
            )
    return results


if __name__ == "__main__":
    main()
