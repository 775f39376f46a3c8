"""A sweep's one report (Markdown, JSON, PNG), computed from its folder alone (`slide sweep-report DIR`).

Per scene and method: each training seed's collision, completion and timeout rates and mean
completion time over its evaluation trials (all evaluation seeds pooled), and the pooled value:
the mean over training seeds with a 95% percentile bootstrap interval of that mean (resampling the
training seeds, N_RESAMPLES resamples from a fixed seed, so the report is reproducible; the
interval describes variation between training runs, which is what a new seed would see). Paired
completion-time differences between methods: at each training seed, on the trials both complete
(same evaluation seed, hence the same initial conditions), A's time minus B's; pooled over seeds as
above. The registered headline rules (comparisons.reports.headline.check_rules) per seed and pooled.

The JSON holds no wall times, paths or commits (those are in the manifest and the Markdown), so a
sweep that was interrupted and resumed writes the same bytes as one that ran straight through.
"""

from __future__ import annotations

import math
import os
from itertools import combinations
from pathlib import Path

import numpy as np

from comparisons.manifest import MANIFEST, read_manifest, run_folder
from comparisons.methods import DISPLAY
from comparisons.reports.headline import check_rules
from slide.io import (
    ArtifactError,
    atomic_write_json,
    atomic_write_text,
    read_json,
    require_keys,
    save_figure,
    undefined_as_null,
)

__all__ = ["bootstrap_ci", "aggregate", "write_report", "N_RESAMPLES", "BOOT_SEED", "LEVEL"]

N_RESAMPLES = 10_000  # bootstrap resamples of the training seeds
BOOT_SEED = 0  # numpy Generator seed of the resampling
LEVEL = 0.95
RATES = ("collision_rate", "completion_rate", "timeout_rate")
METRICS = RATES + ("completion_time_mean",)


def bootstrap_ci(
    values, n_resamples: int = N_RESAMPLES, seed: int = BOOT_SEED, level: float = LEVEL
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of `values` (non-finite ones dropped): resample them
    with replacement `n_resamples` times (indices drawn as one (n_resamples, n) array, as
    scipy.stats.bootstrap draws them), and take the (1 - level)/2 and (1 + level)/2 quantiles
    (linear interpolation) of the resampled means. NaN for no finite value."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, math.nan
    idx = np.random.default_rng(seed).integers(0, x.size, (n_resamples, x.size))
    means = x[idx].mean(axis=-1)
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [a, 1.0 - a])
    return float(lo), float(hi)


def _pooled(values: list[float]) -> dict:
    x = np.asarray(values, dtype=float)
    fin = x[np.isfinite(x)]
    lo, hi = bootstrap_ci(fin)
    return {"mean": float(fin.mean()) if fin.size else math.nan, "lo": lo, "hi": hi, "n_seeds": int(fin.size)}


def read_eval_record(path: Path) -> dict:
    """One task's per-trial evaluation record; unusable content (empty, not JSON, a part missing, of
    the wrong type or length) is an ArtifactError naming the file."""
    rec = read_json(path, "evaluation record")
    require_keys(rec, path, ["collision", "completion", "end_step"], "evaluation record", list)
    require_keys(rec, path, ["dt"], "evaluation record", (int, float))
    require_keys(rec, path, ["eval_seed"], "evaluation record", int)
    lengths = {k: len(rec[k]) for k in ("collision", "completion", "end_step")}
    if len(set(lengths.values())) != 1:
        raise ArtifactError(f"evaluation record {path}: per-trial lists of different lengths {lengths}")
    if not (math.isfinite(rec["dt"]) and rec["dt"] > 0):
        raise ArtifactError(f"evaluation record {path}: dt must be a positive number, got {rec['dt']}")
    return rec


def _seed_row(records: list[dict]) -> tuple[dict, dict]:
    """One training seed's metrics over all its evaluation trials, and its per-trial arrays by eval seed."""
    col = np.concatenate([r["collision"] for r in records]).astype(bool)
    comp = np.concatenate([r["completion"] for r in records]).astype(bool)
    end = np.concatenate([r["end_step"] for r in records])
    times = end[comp] * records[0]["dt"]
    row = {
        "collision_rate": float(col.mean()),
        "completion_rate": float(comp.mean()),
        "timeout_rate": float((~col & ~comp).mean()),
        "trials": int(col.size),
        "completed": int(comp.sum()),
        "completion_time_mean": float(times.mean()) if times.size else math.nan,
    }
    trials = {r["eval_seed"]: (np.asarray(r["completion"], bool), np.asarray(r["end_step"]) * r["dt"]) for r in records}
    return row, trials


def _paired(a: dict, b: dict) -> dict:
    """A's minus B's completion time on the trials both complete, per common training seed, and pooled."""
    per_seed = {}
    for s in sorted(set(a) & set(b), key=int):
        diffs = [ta[ca & cb] - tb[ca & cb] for e, (ca, ta) in sorted(a[s].items()) if e in b[s] for cb, tb in [b[s][e]]]
        d = np.concatenate(diffs) if diffs else np.zeros(0)
        per_seed[s] = {"pairs": int(d.size), "mean_s": float(d.mean()) if d.size else math.nan}
    means = [v["mean_s"] for v in per_seed.values()]
    return {"per_seed": per_seed, "pooled": _pooled(means) | {"pairs": sum(v["pairs"] for v in per_seed.values())}}


def aggregate(out: str | os.PathLike) -> dict:
    """The report's content from the sweep folder's manifest request and its per-trial eval records."""
    out = Path(out)
    req = read_manifest(out / MANIFEST)["request"]
    report = {
        "request": req,
        "missing": [],
        "bootstrap": {
            "method": "percentile",
            "statistic": "mean over training seeds",
            "level": LEVEL,
            "resamples": N_RESAMPLES,
            "seed": BOOT_SEED,
        },
        "scenes": {},
    }
    for scene in req["scenes"]:
        methods: dict[str, dict] = {}
        trials: dict[str, dict] = {}
        for m in req["methods"]:
            per_seed, trials[m] = {}, {}
            for s in req["seeds"]:
                files = [run_folder(out, scene, m, s) / f"eval-s{e}.json" for e in req["eval_seeds"]]
                if not all(f.is_file() for f in files):
                    report["missing"].append(f"{scene}/{m}-s{s}")
                    continue
                per_seed[str(s)], trials[m][str(s)] = _seed_row([read_eval_record(f) for f in files])
            methods[m] = {
                "per_seed": per_seed,
                "pooled": {k: _pooled([r[k] for r in per_seed.values()]) for k in METRICS},
            }
        pairs = {f"{a} - {b}": _paired(trials[a], trials[b]) for a, b in combinations(req["methods"], 2)}
        common = sorted(set.intersection(*(set(methods[m]["per_seed"]) for m in methods)), key=int)
        rules = {
            "per_seed": {s: check_rules({m: methods[m]["per_seed"][s] for m in methods}) for s in common},
            "pooled": check_rules({m: {k: v["mean"] for k, v in methods[m]["pooled"].items()} for m in methods}),
        }
        report["scenes"][scene] = {"methods": methods, "paired_time_differences": pairs, "rules": rules}
    return report


def _pct(v) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{100 * v:.1f}%"


def _sec(v) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.2f}"


def _ci(p: dict, fmt) -> str:
    return f"{fmt(p['mean'])} [{fmt(p['lo'])}, {fmt(p['hi'])}]"


def markdown(report: dict, manifest: dict) -> str:
    req, b = report["request"], report["bootstrap"]
    commits = sorted({r.get("commit") for r in manifest.get("runs", {}).values() if r.get("commit")})
    lines = [
        "# Sweep report",
        "",
        f"Methods {', '.join(req['methods'])} at training seeds {req['seeds']}, preset `{req['preset']}`"
        + (f" with {', '.join(f'{k}={v}' for k, v in req['settings'].items())}" if req["settings"] else "")
        + f"; each policy evaluated against the {req['human']} human, {req['trials']} trials at each of "
        f"evaluation seeds {req['eval_seeds']}.",
        "",
        f"Pooled rows: the mean over training seeds, with its {100 * b['level']:.0f}% percentile bootstrap "
        f"interval ({b['resamples']} resamples of the training seeds, numpy seed {b['seed']}). Time: the mean "
        "over completed trials (— where none completed; such a seed is left out of the pooled time).",
        "",
        f"Produced by `{manifest.get('command') or 'slide sweep'}` at commit(s) {', '.join(c[:12] for c in commits)}.",
        "",
    ]
    for scene, sc in report["scenes"].items():
        lines += [
            f"## Scene {scene}",
            "",
            "| Method | Training seed | Collision | Completion | Timeout | Completion time (s) |",
            "|---|---|---|---|---|---|",
        ]
        for m, v in sc["methods"].items():
            for s, r in v["per_seed"].items():
                lines.append(
                    f"| {DISPLAY.get(m, m)} | {s} | {_pct(r['collision_rate'])} | {_pct(r['completion_rate'])} | "
                    f"{_pct(r['timeout_rate'])} | {_sec(r['completion_time_mean'])} |"
                )
            p = v["pooled"]
            lines.append(
                f"| **{DISPLAY.get(m, m)}** | pooled ({p['collision_rate']['n_seeds']}) | "
                + " | ".join(_ci(p[k], _pct) for k in RATES)
                + f" | {_ci(p['completion_time_mean'], _sec)} |"
            )
        lines += [
            "",
            "Paired completion-time differences (s; A − B on the trials both complete, same evaluation seed):",
            "",
            "| A − B | per training seed: mean (pairs) | pooled mean [interval] | pairs |",
            "|---|---|---|---|",
        ]
        for name, d in sc["paired_time_differences"].items():
            seeds = ", ".join(f"s{s}: {_sec(v['mean_s'])} ({v['pairs']})" for s, v in d["per_seed"].items())
            lines.append(f"| {name} | {seeds} | {_ci(d['pooled'], _sec)} | {d['pooled']['pairs']} |")
        rules = sc["rules"]
        mark = lambda v: "n/a" if v is None else ("holds" if v else "fails")  # noqa: E731
        lines += ["", "Headline rules (comparisons.reports.headline):", "", "| | A | B | C |", "|---|---|---|---|"]
        for s, r in rules["per_seed"].items():
            lines.append(f"| seed {s} | {mark(r['A'])} | {mark(r['B'])} | {mark(r['C'])} |")
        r = rules["pooled"]
        lines += [f"| pooled | {mark(r['A'])} | {mark(r['B'])} | {mark(r['C'])} |", ""]
    if report["missing"]:
        lines += [f"Not yet evaluated (left out above): {', '.join(report['missing'])}.", ""]
    return "\n".join(lines)


def figure(report: dict, path: Path) -> None:
    """Per scene one row: each metric per method, training seeds as dots, the pooled mean with its interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(report["scenes"])
    fig, axes = plt.subplots(len(scenes), len(METRICS), figsize=(3.2 * len(METRICS), 2.8 * len(scenes)), squeeze=False)
    for row, scene in zip(axes, scenes):
        methods = report["scenes"][scene]["methods"]
        for ax, k in zip(row, METRICS):
            scale = 1.0 if k == "completion_time_mean" else 100.0
            for i, v in enumerate(methods.values()):
                ys = np.array([r[k] for r in v["per_seed"].values()], dtype=float) * scale
                ax.plot(
                    np.full(ys.size, i) + np.linspace(-0.12, 0.12, max(ys.size, 1))[: ys.size],
                    ys,
                    "o",
                    color="0.6",
                    ms=4,
                )
                p = {q: math.nan if x is None else x for q, x in v["pooled"][k].items()}  # the JSON's null
                if math.isfinite(p["mean"]):
                    ax.errorbar(
                        i,
                        p["mean"] * scale,
                        yerr=[[(p["mean"] - p["lo"]) * scale], [(p["hi"] - p["mean"]) * scale]],
                        fmt="s",
                        color="k",
                        capsize=4,
                    )
            ax.set_xticks(range(len(methods)), [DISPLAY.get(m, m) for m in methods], fontsize=8)
            ax.set_title(f"{scene}: {k.replace('_', ' ')}" + (" (s)" if scale == 1.0 else " (%)"), fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def write_report(out: str | os.PathLike) -> list[str]:
    """report.json, report.md and report.png in the sweep folder; returns their paths."""
    out = Path(out)
    if not (out / MANIFEST).is_file():
        raise FileNotFoundError(f"no sweep in {out}: it has no {MANIFEST} (run `slide sweep ... --out {out}` first)")
    manifest = read_manifest(out / MANIFEST)
    report = undefined_as_null(aggregate(out))
    files = [out / "report.json", out / "report.md", out / "report.png"]
    atomic_write_json(files[0], report, sort_keys=True)
    atomic_write_text(files[1], markdown(report, manifest))
    figure(report, files[2])
    return [str(f) for f in files]
