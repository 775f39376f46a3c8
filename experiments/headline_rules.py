"""Do the issue-6 adoption rules hold, per training seed and pooled over training seeds? (issue 6)

Reads `slide evaluate` results (JSON files, each of one evaluation seed and any of the methods)
grouped by training seed, averages each method over a group's evaluation seeds, and checks the rules the plan
(`experiments/writeups/scene_choice_plan.md`) registers:

* Rule A: Robust-RA collides in at most 5.0% of the trials and completes at least 90%.
* Rule B (the paper's headline): SLIDE's mean completion time is the lowest of all methods in the
  results and lower than Marginal-RA's; it completes at least as often as Robust-RA; it collides at
  most 1.5 points more than Robust-RA.
* Rule C: SLIDE's mean time is at least 0.1 s below both Robust-RA's and Marginal-RA's.

The pooled row averages the groups' means (each training seed weighs the same). With `--partial`
a group may lack Robust-RA or Marginal-RA (a diagnostic that trains only some of them): its cells read
"not run" and the rules that need the missing method "n/a".

    python experiments/headline_rules.py --group 0=runs/s0/eval_s1.json,runs/s0/eval_s2.json \\
        --group 1=... --group 2=...
    python experiments/headline_rules.py --no-pooled \\
        --group ema=runs/ema14/eval/ema_robust-ra_s1.json,runs/ema14/eval/ema_marginal-ra_s1.json,...
        --group avg3=...
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from comparisons.reports.headline import NEEDED, check_rules  # the registered rules: one definition

METRICS = ("collision_rate", "completion_rate", "timeout_rate", "completion_time_mean")


def mean_results(paths: list[str | Path], needed: tuple[str, ...] = NEEDED) -> dict[str, dict[str, float]]:
    """Per method, each metric's mean over its results in the files (one per evaluation seed; a file
    may hold any of the methods). Every method must be evaluated on the same seeds, each once, and
    each of `needed` must be there."""
    if not paths:
        raise ValueError("a group needs at least one results file")
    runs: dict[str, dict[int, dict]] = {}
    for p in paths:
        rec = json.loads(Path(p).read_text())
        for m, row in rec["methods"].items():
            if rec["seed"] in runs.setdefault(m, {}):
                raise ValueError(f"{p}: {m} at evaluation seed {rec['seed']} is in another file of the group too")
            runs[m][rec["seed"]] = row
    missing = [m for m in needed if m not in runs]
    if missing:
        raise ValueError(f"{', '.join(map(str, paths))}: no results for {', '.join(missing)}")
    seeds = {m: sorted(r) for m, r in runs.items()}
    if len({tuple(v) for v in seeds.values()}) > 1:
        raise ValueError(f"the methods were evaluated on different seeds: {seeds}")
    return {m: {k: sum(row[k] for row in r.values()) / len(r) for k in METRICS} for m, r in runs.items()}


def pooled(groups: dict[str, dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Per method, the mean over the groups of their means (the methods every group holds)."""
    first = next(iter(groups.values()))
    methods = [m for m in first if all(m in g for g in groups.values())]
    return {m: {k: sum(g[m][k] for g in groups.values()) / len(groups) for k in METRICS} for m in methods}


def table(groups: dict[str, dict[str, dict[str, float]]], pool: bool = True) -> str:
    """A markdown table: one row per group (and, with `pool`, the pooled means), each method's
    collisions / completions / timeouts (%) / time (s), and the rules."""
    rows = dict(groups)
    if pool and len(groups) > 1:
        rows["pooled"] = pooled(groups)
    lines = ["| Group | Robust-RA | Marginal-RA | SLIDE | A | B | C |", "|---|---|---|---|---|---|---|"]
    for name, means in rows.items():
        cells = [
            " / ".join(
                [*(f"{100 * means[m][k]:.2f}" for k in METRICS[:3]), f"{means[m]['completion_time_mean']:.3f} s"]
            )
            if m in means
            else "not run"
            for m in NEEDED
        ]
        rules = check_rules(means)
        verdict = {True: "holds", False: "fails", None: "n/a"}
        lines.append(f"| {name} | " + " | ".join(cells) + " | " + " | ".join(verdict[rules[k]] for k in "ABC") + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, dict[str, dict[str, float]]]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--group",
        action="append",
        required=True,
        metavar="NAME=A.json[,B.json...]",
        help="one training seed's results, one file per evaluation seed (and method)",
    )
    ap.add_argument(
        "--partial",
        action="store_true",
        help="allow groups without some of the three methods (their cells read 'not run', "
        "the rules that need them 'n/a'), e.g. a diagnostic that trains two of them",
    )
    ap.add_argument(
        "--no-pooled",
        action="store_true",
        help="leave out the pooled row (groups that are not training seeds, e.g. deployments of one run)",
    )
    a = ap.parse_args(argv)
    groups = {}
    for g in a.group:
        if "=" not in g:
            raise SystemExit(f"--group takes NAME=FILE[,FILE...], got {g!r}")
        name, files = g.split("=", 1)
        groups[name] = mean_results(files.split(","), needed=("slide",) if a.partial else NEEDED)
    print(table(groups, pool=not a.no_pooled))
    return groups


if __name__ == "__main__":
    main()
