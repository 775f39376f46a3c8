"""Retrained policies against the shipped ones on Table I's evaluation (issue 28's check, registered
in docs/research-log.md before the runs): pooled over evaluation seeds, collisions and completions
within 1 point and the mean completion time within 0.05 s.

    python experiments/retrained_vs_shipped.py --shipped 'runs/shipped_eval/s*.json' \
        --retrained robust-ra='runs/seq_paper/robust-ra-s0/eval-s*.json' [--retrained ...] [--out FILE.md]

Every file is a `slide evaluate` JSON (rows under "methods") or a sweep's `eval-sE.json` (one method's
"summary"); each method's row is read from the files that hold it.
"""

from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path

RATE_POINTS, TIME_S = 0.01, 0.05  # the registered tolerances


def pooled(files: list[str], method: str) -> dict:
    """Rates averaged over the files (equal trials each) and the completion time weighted by completions."""
    picked = []
    for f in sorted(files):
        d = json.loads(Path(f).read_text())
        if "summary" in d and d.get("method") == method:  # a sweep's evaluation of one policy
            picked.append((d["summary"], d["trials"], d["eval_seed"]))
        elif method in d.get("methods", {}):
            picked.append((d["methods"][method], d["trials"], d["seed"]))
    if not picked:
        raise SystemExit(f"no file of {files} holds {method}")
    trials = sum(t for _, t, _ in picked)
    out = {
        k: sum(r[k] * t for r, t, _ in picked) / trials for k in ("collision_rate", "completion_rate", "timeout_rate")
    }
    done = sum(r["completion_rate"] * t for r, t, _ in picked)
    out["completion_time_mean"] = sum(r["completion_time_mean"] * r["completion_rate"] * t for r, t, _ in picked) / done
    out["seeds"] = [s for _, _, s in picked]
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shipped", required=True, help="glob of the shipped policies' evaluation JSONs")
    p.add_argument("--retrained", action="append", required=True, metavar="METHOD=GLOB")
    p.add_argument("--out", help="write the Markdown table here too")
    a = p.parse_args()
    lines = [
        "| method | seeds | shipped: coll / compl / timeout / time | retrained | Δ coll, Δ compl (points), Δ time (s) | within |",
        "|---|---|---|---|---|---|",
    ]
    for item in a.retrained:
        method, _, pattern = item.partition("=")
        s, r = pooled(glob.glob(a.shipped), method), pooled(glob.glob(pattern), method)
        if s["seeds"] != r["seeds"]:
            raise SystemExit(f"{method}: shipped seeds {s['seeds']} differ from retrained {r['seeds']}")
        d = {k: r[k] - s[k] for k in ("collision_rate", "completion_rate", "completion_time_mean")}
        ok = (
            abs(d["collision_rate"]) <= RATE_POINTS
            and abs(d["completion_rate"]) <= RATE_POINTS
            and abs(d["completion_time_mean"]) <= TIME_S
        )

        def fmt(x):
            return (
                f"{100 * x['collision_rate']:.2f} / {100 * x['completion_rate']:.2f} / "
                f"{100 * x['timeout_rate']:.2f}% / {x['completion_time_mean']:.3f} s"
            )

        lines.append(
            f"| {method} | {','.join(map(str, s['seeds']))} | {fmt(s)} | {fmt(r)} | "
            f"{100 * d['collision_rate']:+.2f}, {100 * d['completion_rate']:+.2f}, "
            f"{d['completion_time_mean']:+.3f} | {'yes' if ok else 'no'} |"
        )
    text = "\n".join(lines)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
