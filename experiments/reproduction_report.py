"""The reproduction report (docs/reproduction.md): each claim of the paper beside what was measured, on
which scene, at how many training seeds, with the verdict; then every scene and gate tried. Every
number is read from a committed file (paper_results/, experiments/results/, or a registered result
line of experiments/writeups/scene_choice_plan.md where the run itself was not committed), and each
is shown next to that file and the command that made it.

    python experiments/reproduction_report.py            # writes docs/reproduction.md and docs/reproduction_times.png
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from comparisons.reports.headline import check_rules  # noqa: E402
from comparisons.reports.paper_numbers import TABLE1, TABLE2, TABLE3, TABLE4  # noqa: E402

__all__ = ["load", "claims", "replication_means", "plan_result", "scene_rows", "render", "main"]

METHODS = ("robust-ra", "marginal-ra", "slide")
NAMES = {"robust-ra": "Robust-RA", "marginal-ra": "Marginal-RA", "slide": "SLIDE"}
PLAN = "experiments/writeups/scene_choice_plan.md"
REPL = "experiments/results/headline_replication"
SWEEP = "experiments/results/sweep_paper/report.json"
GATE = "experiments/results/contested_gate"
TUBE = "experiments/results/direction_bound/direction_bound.json"


def load(path: str) -> dict:
    """A committed JSON, by its path from the repository root (a clear error naming it if absent)."""
    p = REPO / path
    if not p.is_file():
        raise ValueError(f"reproduction report: {path} is not in the tree")
    return json.loads(p.read_text())


def pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def row_text(r: dict) -> str:
    """collision / completion / timeout / time of one result row."""
    t = r.get("timeout_rate", 1 - r["collision_rate"] - r["completion_rate"])
    return f"{pct(r['collision_rate'])} / {pct(r['completion_rate'])} / {pct(t)} / {r['completion_time_mean']:.2f} s"


def replication_means(seeds=(3, 4, 5), evals=(1, 2)) -> dict:
    """Per training seed and pooled: each method's means over the evaluation seeds of the headline
    replication (capable-human-14, committed evaluations), and the rules A-C on them."""
    keys = ("collision_rate", "completion_rate", "timeout_rate", "completion_time_mean")
    per = {}
    for s in seeds:
        per[s] = {}
        for m in METHODS:
            rows = [load(f"{REPL}/eval/{m}-s{s}_s{e}.json")["methods"][m] for e in evals]
            per[s][m] = {k: sum(r[k] for r in rows) / len(rows) for k in keys}
    pooled = {m: {k: sum(per[s][m][k] for s in seeds) / len(seeds) for k in keys} for m in METHODS}
    return {
        "per_seed": per,
        "pooled": pooled,
        "rules": {s: check_rules(per[s]) for s in seeds} | {"pooled": check_rules(pooled)},
    }


def sweep_summary() -> dict:
    """The fast-robot sweep (training seeds 0-1, eval seeds 0-2): pooled mean and range per method."""
    rep = load(SWEEP)
    sc = rep["scenes"]["fast-robot"]
    return {
        "methods": {m: sc["methods"][m]["pooled"] for m in METHODS},
        "rules": sc["rules"],
        "paired": sc["paired_time_differences"],
        "seeds": rep["request"]["seeds"],
    }


def ood_replication(seeds=(3, 4, 5), evals=(1, 2)) -> dict:
    """SLIDE against the stubborn and adversarial humans on capable-human-14: means over seeds and evals."""
    out = {}
    for h in ("stubborn", "adversarial"):
        rows = [load(f"{REPL}/eval/ood_{h}_slide-s{s}_s{e}.json")["methods"]["slide"] for s in seeds for e in evals]
        out[h] = {k: sum(r[k] for r in rows) / len(rows) for k in ("collision_rate", "completion_rate")}
    return out


def md_interval(path: str, label: str) -> str:
    """The paired difference and its interval of one row ("Interactive: ...") of a committed table's markdown."""
    text = (REPO / path).read_text()
    m = re.search(rf"^- {label}: (\S+ \S+) \(95% interval over trajectories (\[[^\]]*\])\)", text, re.M)
    if m is None:
        raise ValueError(f"reproduction report: no '{label}' paired difference in {path}")
    return f"{m.group(1)} {m.group(2)}"


def produced_by(path: str) -> str:
    """The command a committed report says produced it (its 'Produced by `...`' line)."""
    m = re.search(r"Produced by `([^`]*)`", (REPO / path).read_text())
    if m is None:
        raise ValueError(f"reproduction report: {path} names no command")
    return m.group(1)


def table1_intervals() -> list[str]:
    """Table I's 95% intervals over its 1000 trials, where the committed intervals file exists."""
    path = "paper_results/table1_intervals.json"
    if not (REPO / path).is_file():
        return []
    d = load(path)
    iv = d["methods"]
    parts = [
        f"{NAMES[m]} {iv[m]['completion_time_mean']['value']:.2f} s [{iv[m]['completion_time_mean']['lo']:.2f}, "
        f"{iv[m]['completion_time_mean']['hi']:.2f}], collisions {pct(iv[m]['collision_rate']['value'])} "
        f"[{pct(iv[m]['collision_rate']['lo'])}, {pct(iv[m]['collision_rate']['hi'])}]"
        for m in METHODS
    ]
    how = f"{d['settings']['rates']} rates, {d['settings']['completion_time']['method']} times"
    return [f"the same trials' 95% intervals ({how}): " + "; ".join(parts) + f" [`{path}`]"]


def headline_claim() -> dict:
    t1 = load("paper_results/table1_closed_loop.json")["methods"]
    sw, rp = sweep_summary(), replication_means()
    p = {m: TABLE1[m] for m in METHODS}
    rules_t1 = check_rules(t1)
    sw_t = {m: sw["methods"][m]["completion_time_mean"] for m in METHODS}
    paired = sw["paired"]["robust-ra - slide"]["pooled"]
    measured = [
        "fast-robot, shipped policies (1 training seed), Table I (1000 trials, seed 0): time "
        + ", ".join(f"{NAMES[m]} {t1[m]['completion_time_mean']:.2f} s" for m in METHODS)
        + f"; collisions {', '.join(pct(t1[m]['collision_rate']) for m in METHODS)}; rule B "
        f"{'holds' if rules_t1['B'] else 'fails'} [`paper_results/table1_closed_loop.json`; "
        f"`{load('paper_results/reproduce_meta.json')['command']}`]",
        *table1_intervals(),
        f"fast-robot, {len(sw['seeds'])} training seeds x eval seeds 0-2 (3000 trials each): pooled time [range over seeds] "
        + ", ".join(f"{NAMES[m]} {t['mean']:.3f} s [{t['lo']:.3f}, {t['hi']:.3f}]" for m, t in sw_t.items())
        + f"; paired Robust-RA - SLIDE {paired['mean']:+.3f} s [{paired['lo']:+.3f}, {paired['hi']:+.3f}]; rule B "
        + ", ".join(f"seed {s}: {'holds' if r['B'] else 'fails'}" for s, r in sw["rules"]["per_seed"].items())
        + f", pooled {'holds' if sw['rules']['pooled']['B'] else 'fails'} [`{SWEEP}`; "
        f"`{produced_by(SWEEP.replace('.json', '.md'))}`]",
        "capable-human-14 headline candidate, training seeds 3-5 x eval seeds 1-2: pooled "
        + ", ".join(f"{NAMES[m]} {row_text(rp['pooled'][m])}" for m in METHODS)
        + "; rules A/B/C "
        + ", ".join(
            f"{'seed ' if s != 'pooled' else ''}{s}: {''.join('y' if v else 'n' for v in r.values())}"
            for s, r in rp["rules"].items()
        )
        + f" [`{REPL}/eval/*.json`; commands in `{REPL}/README.md`]",
    ]
    return {
        "claim": "Table I: SLIDE completes faster than Robust-RA and Marginal-RA at equal safety",
        "paper": f"time {p['slide'][2]} / {p['robust-ra'][2]} / {p['marginal-ra'][2]} s (SLIDE / Robust-RA / "
        f"Marginal-RA); collisions {p['slide'][0]} / {p['robust-ra'][0]} / {p['marginal-ra'][0]}%",
        "measured": measured,
        "verdict": "not reproduced: on no scene, pooled or at any training seed, do rules A, B and C hold together",
    }


def predictor_claims() -> list[dict]:
    out = []
    for key, stat, label, table, paper_tab in (
        ("fde", "interactive", "Interactive", "table2_prediction_error", TABLE2),
        ("bound_size", "all", "All data", "table3_control_bounds", TABLE3),
    ):
        measured = []
        for folder in ("", "speed-limited/", "viscous/"):
            path = f"paper_results/{folder}{table}.json"
            d = load(path)
            c, m = d["cbp"][stat][key], d["marginal"][stat][key]
            fmt = (lambda v: f"{v:.3f} m") if key == "fde" else (lambda v: f"[{v[0]:.1f}, {v[1]:.1f}] N·m")
            scene = folder.strip("/") or "fast-robot"
            measured.append(
                f"{scene}: CBP {fmt(c)} against marginal {fmt(m)}, paired CBP - marginal "
                f"{md_interval(path.replace('.json', '.md'), label)} [`{path}`; `{produced_by(path.replace('.json', '.md'))}`]"
            )
        pc, pm = paper_tab["cbp"][stat], paper_tab["marginal"][stat]
        if key == "fde":
            claim, paper = (
                "Table II: the CBP predicts interactive motion better (FDE)",
                f"FDE {pc[1]} against {pm[1]} m",
            )
        else:
            claim, paper = (
                "Table III: the CBP's inferred bound is smaller",
                f"[{pc[0]}, {pc[1]}] against [{pm[0]}, {pm[1]}] N·m",
            )
        out.append(
            {
                "claim": claim,
                "paper": paper,
                "measured": measured,
                "verdict": "reproduced (the direction, on all three scenes; the magnitudes differ)",
            }
        )
    return out


def robustness_claim() -> dict:
    t4 = load("paper_results/table4_ood_humans.json")["humans"]
    ood = ood_replication()
    return {
        "claim": "Table IV: SLIDE stays safe against humans its predictor does not model (stubborn, adversarial)",
        "paper": "collisions "
        + " / ".join(f"{TABLE4[h][0]}%" for h in ("influenceable", "stubborn", "adversarial"))
        + ", completion "
        + " / ".join(f"{TABLE4[h][1]}%" for h in ("influenceable", "stubborn", "adversarial"))
        + " (influenceable / stubborn / adversarial)",
        "measured": [
            "fast-robot, shipped SLIDE (1 training seed), 1000 trials seed 0: "
            + ", ".join(f"{h} {pct(t4[h]['collision_rate'])} / {pct(t4[h]['completion_rate'])}" for h in t4)
            + " (collision / completion) [`paper_results/table4_ood_humans.json`; "
            f"`{produced_by('paper_results/table4_ood_humans.md')}`]",
            "capable-human-14 candidate SLIDE, training seeds 3-5 x eval seeds 1-2: "
            + ", ".join(f"{h} {pct(v['collision_rate'])} / {pct(v['completion_rate'])}" for h, v in ood.items())
            + f" [`{REPL}/eval/ood_*.json`; commands in `{REPL}/README.md`]",
        ],
        "verdict": "reproduced for safety (collisions 0.1-2.0% on both scenes, the paper's 1.8-3.8%); completion holds "
        "on fast-robot but not on capable-human-14, where SLIDE times out against both humans",
    }


def fig5_claim() -> dict:
    sw = sweep_summary()["paired"]
    parts = [
        f"{k} {v['pooled']['mean']:+.3f} s [{v['pooled']['lo']:+.3f}, {v['pooled']['hi']:+.3f}] ({v['pooled']['pairs']} pairs)"
        for k, v in sw.items()
    ]
    return {
        "claim": "Fig. 5: SLIDE influences the human to yield and so reaches before the robust and marginal policies",
        "paper": "qualitative: one rollout",
        "measured": [
            "fast-robot: `paper_results/fig5_rollouts.md` shows one trial chosen by a stated rule (SLIDE's time "
            "furthest below the slowest method's), so such trials exist; over all trials the paired completion-time "
            "differences, pooled over training seeds 0-1 (range over seeds), are " + "; ".join(parts) + f" [`{SWEEP}`]",
        ],
        "verdict": "not reproduced as the typical outcome: a selected trial only; on average the three policies tie",
    }


def claims() -> list[dict]:
    return [headline_claim(), *predictor_claims(), robustness_claim(), fig5_claim()]


def plan_result(key: str, pattern: str) -> tuple[int, str]:
    """(line, excerpt) of the registered result that starts with `key` in the plan file: the block of
    that line and its continuation lines, comment marks dropped, searched with `pattern` (group 1)."""
    lines = (REPO / PLAN).read_text().splitlines()
    for i, line in enumerate(lines):
        if line.startswith(key):
            block = " ".join(x.lstrip("# ").strip() for x in lines[i : i + 6])
            m = re.search(pattern, block)
            if m is None:
                raise ValueError(f"reproduction report: {PLAN}:{i + 1} does not match {pattern!r}")
            return i + 1, m.group(1)
    raise ValueError(f"reproduction report: no line starting {key!r} in {PLAN}")


# pilots whose runs were not committed: (scene and change, training seeds, plan line start, excerpt pattern,
# why not adopted)
PILOTS = (
    (
        "fast-robot (the default since)",
        "0 (Robust-RA 0-1)",
        "# result Sun Dec 13 19:22:55",
        r"seeds 1,2: (.*?)\. Rule B",
        "adopted as the scene (Rule A); Rule B fails: SLIDE not the fastest",
    ),
    (
        "fast-robot-1.4 (robot 1.4 rad/s)",
        "0",
        "# fast-robot-1.4 result",
        r"time\): (.*?)\. Rule B",
        "Rule B fails: SLIDE faster than Marginal-RA, not than Robust-RA",
    ),
    (
        "capable-human (human box ±18 N·m, effort 10)",
        "0",
        "# capable-human result",
        r"eval\.sh\): (.*?)\. Rule A",
        "Rule B fails on time: Robust-RA the fastest",
    ),
    (
        "far-human (human base 1.05 m)",
        "0 (Robust-RA only)",
        "# far-human result",
        r"time\): (.*?)\. Robust-RA does not wait",
        "a measurement: Robust-RA does not wait, so no caution for SLIDE to remove",
    ),
    (
        "far-human + failure penalty 1.5",
        "0",
        "# far-human + P = 1.5 result",
        r"fhp/eval\): (.*?)\. Rule A",
        "Rule A fails: Robust-RA collides in 8.4%",
    ),
    (
        "fast-robot + penalty + propagated failure",
        "0",
        "# fast-robot + P = 1.5 + propagate result",
        r"Means: (.*?)\.\s",
        "Rule B fails on time; the time order flips between training seeds",
    ),
    (
        "capable-human + penalty + propagate",
        "0",
        "# capable-human + propagate result",
        r"Means: (.*?)\.\s",
        "Rule A fails: Robust-RA waits for ever in a quarter of the starts",
    ),
    (
        "capable-human-14 (box ±14) + penalty + propagate",
        "0",
        "# capable-human-14 + propagate result",
        r"Means: (.*?)\.\s",
        "Rule B fails (SLIDE the slowest), C fails",
    ),
    (
        "capable-human-14 + deterministic robot target",
        "0",
        "# deterministic-target result",
        r"Means: (.*?)\.\s",
        "Rule B fails on completion only (SLIDE 97.90% < Robust-RA 99.00%); C holds",
    ),
    (
        "capable-human-14 + mean-action share 0.25",
        "0 (1: next plan line)",
        "# mean-action result",
        r"Means: (.*?)\.\s",
        "Rule B fails on time (Robust-RA faster); at training seed 1 SLIDE times out 25.9%",
    ),
    (
        "capable-human-14 + n-step 10, training seeds 0-1",
        "0-1",
        "# n-step result",
        r"timeout/time; [^)]*\): (.*?)\.\s",
        "Rule B fails at both seeds",
    ),
    (
        "capable-human-14 + margin shaping",
        "0",
        "# margin-shaping result",
        r"Means: (.*?)\.\s",
        "Rule B fails on collisions (SLIDE 1.85%)",
    ),
    (
        "capable-human-14 + last-3 weight average, seeds 0-1",
        "0-1",
        "# weight-average result",
        r"timeout/time; [^)]*\): (.*?)\.\s",
        "A, B, C not at both seeds",
    ),
    ("capable-human-14 + robot EMA", "0", "# EMA result", r"EMA \(registered\): (.*?):", "A, B and C fail"),
    (
        "capable-human-14 candidate, 80,000 gradient steps, seeds 3-4",
        "3-4",
        "# training-budget result",
        r"80k, same runs: (.*?)\.\s",
        "SLIDE slower than Marginal-RA at both seeds",
    ),
)


def shipped_rows() -> list[dict]:
    """The scenes with committed Table I results: each shipped set, the sweep and the replication."""
    rows = []
    for folder, scene in (
        ("speed-limited/", "speed-limited (the first default)"),
        ("viscous/", "viscous"),
        ("", "fast-robot (shipped)"),
    ):
        t1 = load(f"paper_results/{folder}table1_closed_loop.json")["methods"]
        meta = load(f"paper_results/{folder}reproduce_meta.json")
        r = check_rules(t1)
        rows.append(
            {
                "scene": scene,
                "seeds": "1 (0)",
                "numbers": "; ".join(f"{NAMES[m]} {row_text(t1[m])}" for m in METHODS),
                "source": f"`paper_results/{folder}table1_closed_loop.json`; `{meta['command']}` at {meta['commit'][:7]}",
                "why": "rules " + "".join(f"{k} {'holds' if v else 'fails'}, " for k, v in r.items()).rstrip(", "),
            }
        )
    sw = sweep_summary()
    rows.append(
        {
            "scene": "fast-robot, today's code",
            "seeds": "2 (0-1)",
            "numbers": "; ".join(
                f"{NAMES[m]} {pct(v['collision_rate']['mean'])} / {pct(v['completion_rate']['mean'])} / "
                f"{pct(v['timeout_rate']['mean'])} / {v['completion_time_mean']['mean']:.2f} s"
                for m, v in sw["methods"].items()
            ),
            "source": f"`{SWEEP}`; `{produced_by(SWEEP.replace('.json', '.md'))}`",
            "why": "pooled rule B fails (the three within 0.01 s)",
        }
    )
    rp = replication_means()
    rows.append(
        {
            "scene": "capable-human-14 candidate (all adopted flags)",
            "seeds": "3 (3-5)",
            "numbers": "; ".join(f"{NAMES[m]} {row_text(rp['pooled'][m])}" for m in METHODS),
            "source": f"`{REPL}/eval/*.json` (means over eval seeds 1-2); `{REPL}/README.md`",
            "why": "pooled A, B, C fail; B holds at seed 4 only",
        }
    )
    return rows


def pilot_rows() -> list[dict]:
    rows = []
    for scene, seeds, key, pattern, why in PILOTS:
        line, text = plan_result(key, pattern)
        rows.append(
            {
                "scene": scene,
                "seeds": seeds,
                "numbers": text,
                "source": f"`{PLAN}:{line}` (runs not committed; command in the registration above it)",
                "why": why,
            }
        )
    return rows


def gate_rows() -> list[dict]:
    rows = []
    g12 = {**load(f"{GATE}/g1_g2.json")["results"], **load(f"{GATE}/round2/g1_g2.json")["results"]}
    for name, r in g12.items():
        rows.append(
            {
                "scene": f"{name} (gate G1-G2, no training)",
                "seeds": "-",
                "numbers": f"G1: NoSafety {pct(r['nosafety_influenceable']['collision_rate'])} (stubborn "
                f"{pct(r['nosafety_stubborn']['collision_rate'])}); G2: read {pct(r['nosafety_reading']['reads_it'])} / "
                f"{pct(r['straight_line_reading']['reads_it'])}",
                "source": f"`{GATE}/` g1_g2.json; `python experiments/contested_gate.py`",
                "why": f"G1 {'holds' if r['G1'] else 'fails'}, G2 {'holds' if r['G2'] else 'fails'}",
            }
        )
    g3 = "python experiments/contested_gate.py --scenes contested-wide-near --g3 --predictors"
    for rnd, what, args in (
        ("round2", "CBP bound, Eq. 3-4", "runs/cwn/predictors"),
        ("round3", "conformal z", "runs/cwn/conformal/predictors-alpha0.1"),
        ("round4", "next step only", "runs/cwn/predictors --bound-steps 1"),
    ):
        r = load(f"{GATE}/{rnd}/g3.json")["results"]["contested-wide-near"]
        rows.append(
            {
                "scene": f"contested-wide-near G3 ({what})",
                "seeds": "-",
                "numbers": f"intercepting human collides {pct(r['cbp_bound']['collision_rate'])} inside the bound, "
                f"{pct(r['full_box']['collision_rate'])} with the whole box",
                "source": f"`{GATE}/{rnd}/g3.json`; `{g3} {args}` (as registered; the JSON's command line was not recorded)",
                "why": "G3 fails: a torque bound limits effort, not direction",
            }
        )
    if (REPO / TUBE).is_file():
        t = load(TUBE)
        rows.append(
            {
                "scene": "contested-wide-near G3 (`slide-ee-tube`: position tube, beyond the paper)",
                "seeds": "-",
                "numbers": f"collides {pct(t['tube']['collision_rate'])} inside the tube (z = {t['z_calibrated']:.2f}), "
                f"{pct(t['full_box']['collision_rate'])} with the whole box; held-out coverage "
                + ", ".join(f"{h} {pct(v['coverage'])}" for h, v in t["coverage"].items()),
                "source": f"`{TUBE}`; `{t['command']}`",
                "why": (
                    "G3 and coverage pass: candidate for a later sweep"
                    if t["passes"]
                    else f"G3 {'passes' if t['G3_tube'] else 'fails'}, coverage {'passes' if t['coverage_rule'] else 'fails'}"
                ),
            }
        )
    return rows


def scene_rows() -> list[dict]:
    return shipped_rows() + pilot_rows() + gate_rows()


def summary_lines() -> list[str]:
    """At most ten lines for the README's "What reproduces" section, from the same numbers."""
    t1 = load("paper_results/table1_closed_loop.json")["methods"]
    sw, rp = sweep_summary(), replication_means()
    t = {m: sw["methods"][m]["completion_time_mean"]["mean"] for m in METHODS}
    p = rp["pooled"]
    lines = [
        "Not reproduced: the headline (SLIDE faster than Robust-RA and Marginal-RA at equal safety). On fast-robot",
        f"SLIDE / Robust-RA / Marginal-RA take {t1['slide']['completion_time_mean']:.2f} / "
        f"{t1['robust-ra']['completion_time_mean']:.2f} / {t1['marginal-ra']['completion_time_mean']:.2f} s "
        f"(Table I; the paper 1.9 / 2.6 / 2.5 s), {t['slide']:.3f} / {t['robust-ra']:.3f} / {t['marginal-ra']:.3f} s "
        f"over {len(sw['seeds'])} training seeds;",
        f"on the capable-human-14 candidate, over 3 fresh training seeds, {p['slide']['completion_time_mean']:.2f} / "
        f"{p['robust-ra']['completion_time_mean']:.2f} / {p['marginal-ra']['completion_time_mean']:.2f} s, "
        "rules A, B and C holding together at no seed.",
        "Reproduced: the CBP's lower interactive FDE (Table II) and smaller bound (Table III) on three scenes, and",
        "SLIDE's low collision rates against stubborn and adversarial humans (Table IV).",
        "A contested scene (contested-wide-near) passed gates G1-G2, but no torque bound passed G3: it limits how",
        "hard the person pushes, not where it goes.",
    ]
    if (REPO / TUBE).is_file():
        tb = load(TUBE)
        lines.append(
            f"A position tube on the predicted hand (beyond the paper) cut interceptions to "
            f"{pct(tb['tube']['collision_rate'])} from {pct(tb['full_box']['collision_rate'])}, short of G3's half, "
            f"and held {pct(tb['coverage']['influenceable']['coverage'])} of held-out motion (rule 90%): not adopted."
        )
    lines.append(
        "Per claim, scene and seed, with sources: docs/reproduction.md; the measurements: docs/research-log.md."
    )
    return lines


def table(rows: list[dict], cols: tuple[tuple[str, str], ...]) -> list[str]:
    out = ["| " + " | ".join(h for h, _ in cols) + " |", "|" + "---|" * len(cols)]
    out += ["| " + " | ".join(str(r[k]).replace("|", "/") for _, k in cols) + " |" for r in rows]
    return out


def figure(path: Path) -> None:
    """Per-training-seed mean completion times of the three methods on the two scenes with seed sets."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rep = load(SWEEP)["scenes"]["fast-robot"]["methods"]
    rp = replication_means()["per_seed"]
    panels = (
        (
            "fast-robot (training seeds 0-1, eval seeds 0-2)",
            {m: [v["completion_time_mean"] for v in rep[m]["per_seed"].values()] for m in METHODS},
        ),
        (
            "capable-human-14 candidate (seeds 3-5, eval seeds 1-2)",
            {m: [rp[s][m]["completion_time_mean"] for s in rp] for m in METHODS},
        ),
    )
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, (title, times) in zip(axes, panels):
        for i, m in enumerate(METHODS):
            v = times[m]
            ax.plot([i] * len(v), v, "o", color=f"C{i}", alpha=0.7)
            ax.errorbar(
                i + 0.15,
                sum(v) / len(v),
                yerr=[[sum(v) / len(v) - min(v)], [max(v) - sum(v) / len(v)]],
                fmt="s",
                color=f"C{i}",
                capsize=4,
            )
            ax.plot(i + 0.3, TABLE1[m][2], "x", color="k")
        ax.set_xticks(range(3), [NAMES[m] for m in METHODS])
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("mean completion time (s)")
    fig.suptitle("dots: training seeds; squares: mean and range over seeds; x: the paper's Table I", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def render(with_figure: bool = True) -> str:
    cl = claims()
    lines = [
        "# Reproduction report: SLIDE (Pandya, Liu, Bajcsy)",
        "",
        "Generated by `python experiments/reproduction_report.py` from committed files only; every number",
        "is shown with the file it is read from and the command that made that file. Do not edit by hand:",
        "`tests/test_reproduction_doc.py` re-derives key numbers from the JSONs and checks they are stated here.",
        "Rates are collision / completion / timeout, times the mean over completed trials.",
        "",
        "## Summary",
        "",
        *summary_lines(),
        "",
        "## Verdicts",
        "",
        *table(cl, (("Claim", "claim"), ("Paper", "paper"), ("Verdict", "verdict"))),
        "",
        "## What was measured, per claim",
    ]
    for c in cl:
        lines += ["", f"### {c['claim']}", "", f"Paper: {c['paper']}.", ""]
        lines += [f"- {m}" for m in c["measured"]]
        lines += ["", f"Verdict: **{c['verdict']}**."]
    if with_figure:
        lines += [
            "",
            "## Completion times per training seed",
            "",
            "![completion times](reproduction_times.png)",
            "",
            f"From `{SWEEP}` and `{REPL}/eval/*.json`.",
        ]
    lines += [
        "",
        "## Every scene and gate tried",
        "",
        "Registered before each run in `experiments/writeups/scene_choice_plan.md` or `docs/research-log.md`.",
        "Rules (`comparisons/reports/headline.py`): A Robust-RA safe (<= 5% collisions, >= 90% completions); B the",
        "paper's headline; C SLIDE >= 0.1 s faster than both. Gates (`experiments/contested_gate.py`): G1",
        "NoSafety collides 20-35%, G2 the human reads the robot's goal, G3 an intercepting human inside the",
        "bound collides at most half as often as with the whole box and 10 points less. Pilot numbers are",
        "quoted from their registered result line: collision % / completion % / [timeout %] / time s.",
        "",
        *table(
            scene_rows(),
            (
                ("Scene / what changed", "scene"),
                ("Training seeds", "seeds"),
                ("Numbers", "numbers"),
                ("Source", "source"),
                ("Why not adopted", "why"),
            ),
        ),
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/reproduction.md")
    ap.add_argument("--no-figure", action="store_true")
    a = ap.parse_args(argv)
    from slide.io import atomic_write_text

    out = REPO / a.out
    text = render(with_figure=not a.no_figure)
    if not a.no_figure:
        figure(out.parent / "reproduction_times.png")
    atomic_write_text(out, text)
    print(f"wrote {a.out}")
    return text


if __name__ == "__main__":
    main()
