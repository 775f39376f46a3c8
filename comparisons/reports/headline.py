"""The registered adoption rules (the registered plan file), one definition for the investigation's checks,
the sweep reports and the README's summary.

* Rule A: Robust-RA collides in at most 5.0% of the trials and completes at least 90%.
* Rule B (the paper's headline): SLIDE's mean completion time is the lowest of all methods in the
  results and lower than Marginal-RA's; it completes at least as often as Robust-RA; it collides at
  most 1.5 points more than Robust-RA.
* Rule C: SLIDE's mean time is at least 0.1 s below both Robust-RA's and Marginal-RA's.
"""

from __future__ import annotations

from comparisons.reports.paper_numbers import TABLE1

NEEDED = ("robust-ra", "marginal-ra", "slide")
COLLISION_SLACK = 0.015  # Rule B: SLIDE may collide this much more often than Robust-RA
TIME_MARGIN_S = 0.1  # Rule C: SLIDE's lead over both other policies


def check_rules(means: dict[str, dict[str, float]]) -> dict[str, bool | None]:
    """Rules A, B and C on one set of per-method results (rates as fractions, times in seconds);
    None for a rule that needs a method the results lack (A needs Robust-RA, B and C all three)."""
    r = means.get("robust-ra")
    rule_a = None if r is None else r["collision_rate"] <= 0.05 and r["completion_rate"] >= 0.90
    if not all(k in means for k in NEEDED):
        return {"A": rule_a, "B": None, "C": None}
    assert r is not None  # robust-ra is one of NEEDED
    m, s = means["marginal-ra"], means["slide"]
    t = s["completion_time_mean"]
    others = [v["completion_time_mean"] for k, v in means.items() if k != "slide"]
    rule_b = (
        t < min(others)
        and t < m["completion_time_mean"]
        and s["completion_rate"] >= r["completion_rate"]
        and s["collision_rate"] <= r["collision_rate"] + COLLISION_SLACK
    )
    rule_c = t <= r["completion_time_mean"] - TIME_MARGIN_S and t <= m["completion_time_mean"] - TIME_MARGIN_S
    return {"A": rule_a, "B": rule_b, "C": rule_c}


def headline_summary(results: dict) -> str:
    """Two sentences for the README from a Table I results record: which method is fastest, and whether
    the paper's headline (Rule B) holds on these trials, with the numbers it turns on."""
    rows = results["methods"]
    if not all(k in rows for k in NEEDED):
        return "The headline needs Robust-RA, Marginal-RA and SLIDE; train them to check it."
    done = {k: v for k, v in rows.items() if v["completion_rate"] > 0}
    fastest = min(done, key=lambda k: done[k]["completion_time_mean"])
    s, r, m = rows["slide"], rows["robust-ra"], rows["marginal-ra"]
    holds = check_rules(rows)["B"]
    p_s, p_r, p_m = TABLE1["slide"], TABLE1["robust-ra"], TABLE1["marginal-ra"]
    pct = lambda x: f"{100 * x:.1f}%"  # noqa: E731
    return (
        f"On Table I's {results['trials']} trials (seed {results['seed']}) the paper's headline "
        f"{'holds' if holds else 'does not hold'}: the fastest method is `{fastest}` "
        f"({done[fastest]['completion_time_mean']:.2f} s); SLIDE takes {s['completion_time_mean']:.2f} s against "
        f"Robust-RA's {r['completion_time_mean']:.2f} s and Marginal-RA's {m['completion_time_mean']:.2f} s "
        f"(the paper: {p_s[2]}, {p_r[2]}, {p_m[2]} s), completes {pct(s['completion_rate'])} against Robust-RA's "
        f"{pct(r['completion_rate'])} and collides in {pct(s['collision_rate'])} against "
        f"{pct(r['collision_rate'])} (the rule allows {100 * COLLISION_SLACK:.1f} points more)."
    )
