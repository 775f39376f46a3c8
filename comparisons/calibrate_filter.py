"""`slide calibrate-filter`: choose the SLIDE value filter's threshold on calibration seeds.

The filter keeps NoSafety's torque while SLIDE's worst-case value of it is at most a threshold.
Threshold 0 is the value's own sign; a learned value is only approximately right, so the
threshold is chosen, never on the evaluation seed: on calibration seeds (default 1 and 2) every
candidate runs against the influenceable human, and the largest threshold (the least
intervention) whose collision rate is at most SLIDE's own plus `tolerance` wins. The choice, the
sweep and the command are written beside the SLIDE checkpoint (`filter.json`), which the
"slide-filter" method reads; without that file it uses threshold 0 and says so.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from comparisons.evaluate import Trials, run_closed_loop, summarise_outcomes
from safefilters.interface import Filtered
from safefilters.value_filter import ValueFilterConfig
from slide.deploy import GameTracker, LearnedValueFilter, Tracking, policy_controller
from slide.io import ArtifactError, atomic_write_json, git_commit, read_json, require_keys, undefined_as_null
from slide.nominal import NominalController
from slide.paths import policy_dir
from slide.policy_io import load_policy
from slide.scene import Scene

FILTER_NAME = "filter.json"  # beside the SLIDE export: the calibrated threshold


def filter_file() -> Path:
    """The shipped SLIDE filter's calibration file."""
    return policy_dir("slide") / FILTER_NAME


DEFAULT_THRESHOLDS = (-0.1, -0.05, -0.02, 0.0, 0.02, 0.05, 0.1, 0.2)


def load_filter_config(path: Path | None = None) -> tuple[ValueFilterConfig, str]:
    """The calibrated config and where it came from (a missing file gives threshold 0); unusable
    content (empty, not JSON, no finite number as `threshold`) is an ArtifactError naming the file."""
    path = filter_file() if path is None else path
    if not path.is_file():
        return ValueFilterConfig(), f"threshold 0 (uncalibrated: run `slide calibrate-filter` to write {path})"
    how = "run `slide calibrate-filter` to rewrite it"
    try:
        rec = read_json(path, "filter calibration")
        require_keys(rec, path, ["threshold"], "filter calibration", (int, float))
        config = ValueFilterConfig(threshold=rec["threshold"])
    except ArtifactError as e:
        raise ArtifactError(f"{e}; {how}") from None
    except ValueError as e:  # ValueFilterConfig's own check (a bool, NaN or inf threshold)
        raise ArtifactError(f"filter calibration {path}: {e}; {how}") from None
    return config, f"threshold {rec['threshold']} from {path}"


def choose_threshold(sweep: dict[float, dict], reference_collision: float, tolerance: float) -> tuple[float, bool]:
    """(threshold, feasible): the largest threshold whose collision rate is within `tolerance` of
    the reference; if none is, the smallest threshold tried (the most cautious) and False."""
    allowed = [th for th, r in sweep.items() if r["collision_rate"] <= reference_collision + tolerance]
    return (max(allowed), True) if allowed else (min(sweep), False)


def calibrate(
    seeds: list[int],
    trials: int,
    thresholds: list[float],
    tolerance: float,
    out: Path | None = None,
    command: str = "slide calibrate-filter",
) -> dict:
    if 0 in seeds:
        raise ValueError("seed 0 is the evaluation seed of the tables; calibrate on other seeds")
    if not thresholds:
        raise ValueError("no thresholds to try")
    t0 = time.perf_counter()
    scene = Scene()
    solver, game = load_policy("slide")
    batches = [Trials.sample(scene, trials, s) for s in seeds]

    def rates(make) -> dict:
        rows = [
            summarise_outcomes(run_closed_loop(scene, make(), "influenceable", b, progress=False), scene.config.dt)
            for b in batches
        ]
        return {k: float(np.mean([r.get(k, 0.0) for r in rows])) for k in rows[0]} | {
            "intervention_share": float(np.mean([r.get("intervention_share", 0.0) for r in rows]))
        }

    def value_filtered(th: float) -> Tracking:
        tracker = GameTracker(game)
        return Tracking(
            Filtered(NominalController(scene), LearnedValueFilter(solver, tracker, ValueFilterConfig(threshold=th))),
            tracker,
        )

    reference = rates(lambda: policy_controller(solver, game))
    sweep = {}
    for th in sorted(thresholds):
        sweep[th] = rates(lambda th=th: value_filtered(th))
    chosen, feasible = choose_threshold(sweep, reference["collision_rate"], tolerance)
    rec = {
        "threshold": chosen,
        "rule": f"largest threshold with collision rate <= SLIDE's + {tolerance:g} "
        f"on the calibration seeds (else the smallest tried)",
        "feasible": feasible,
        "seeds": seeds,
        "trials_per_seed": trials,
        "slide": reference,
        "sweep": {f"{th:g}": r for th, r in sweep.items()},
        "command": command,
        "commit": git_commit(),
        "wall_time_s": round(time.perf_counter() - t0, 1),
    }
    atomic_write_json(filter_file() if out is None else out, undefined_as_null(rec))  # a rate's undefined time: null
    return rec


def sweep_table(rec: dict) -> str:
    """The calibration sweep as Markdown."""
    lines = ["| Threshold | Collision | Completion | Time (s) | Intervention share |", "|---|---|---|---|---|"]
    s = rec["slide"]
    lines.append(
        f"| SLIDE policy (reference) | {100 * s['collision_rate']:.1f}% | {100 * s['completion_rate']:.1f}% "
        f"| {s['completion_time_mean']:.2f} | - |"
    )
    for th, r in rec["sweep"].items():
        mark = " (chosen)" if float(th) == rec["threshold"] else ""
        lines.append(
            f"| {th}{mark} | {100 * r['collision_rate']:.1f}% | {100 * r['completion_rate']:.1f}% "
            f"| {r['completion_time_mean']:.2f} | {100 * r['intervention_share']:.1f}% |"
        )
    return "\n".join(lines)


def calibration_report(rec: dict, filter_out: Path | str, command: str) -> str:
    """The calibration's Markdown report: the rule, the chosen threshold, the sweep and its provenance."""
    return "\n".join(
        [
            "# SLIDE filter: threshold calibration",
            "",
            f"NoSafety wrapped by SLIDE's value filter against the influenceable human, {rec['trials_per_seed']} "
            f"trials on each of seeds {rec['seeds']} (never seed 0, the tables' seed); rates averaged over seeds.",
            "",
            f"Rule: {rec['rule']}. Chosen threshold: **{rec['threshold']:g}**, saved to `{filter_out}`.",
            "",
            sweep_table(rec),
            "",
            f"Produced by `{command}` at commit `{rec['commit']}` in {rec['wall_time_s']:.0f} s.",
            "",
        ]
    )
