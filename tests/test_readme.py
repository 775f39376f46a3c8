"""The README's numbers are the committed results': every block `slide reproduce` writes is checked
against the JSON it was written from, and the README links nothing outside the repository."""

import json
import re
from pathlib import Path

from comparisons.orchestration.reproduce import TABLE1_METHODS, scene_summary
from comparisons.reports.headline import check_rules, headline_summary
from comparisons.reports.paper_numbers import TABLE1
from comparisons.reports.tables import markdown_table
from slide.config import SceneConfig

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def block(name: str) -> str:
    m = re.search(rf"<!-- {name}:start -->\n(.*?)\n?<!-- {name}:end -->", README, re.S)
    assert m, f"README lacks the {name} block"
    return m.group(1).strip()


def committed_table1() -> tuple[dict, str]:
    res = json.loads((ROOT / "paper_results" / "table1_closed_loop.json").read_text())
    # the JSON's keys are sorted; the table lists the methods in reproduce's order
    res["methods"] = {m: res["methods"][m] for m in TABLE1_METHODS if m in res["methods"]}
    md = (ROOT / "paper_results" / "table1_closed_loop.md").read_text()
    provenance = next(line for line in md.splitlines() if line.startswith("Produced by"))
    return res, provenance


def test_readme_table1_is_the_committed_json():
    res, provenance = committed_table1()
    assert block("table1") == (markdown_table(res, TABLE1) + "\n" + provenance).strip()


def test_readme_headline_is_computed_from_the_committed_json():
    res, provenance = committed_table1()
    assert block("headline") == (headline_summary(res) + "\n" + provenance).strip()


def test_readme_scene_is_the_default_scene_config():
    assert block("scene") == scene_summary(SceneConfig())


def test_readme_links_stay_inside_the_repository():
    targets = re.findall(r"\]\(([^)]+)\)", README)
    assert not [t for t in targets if "://" in t or t.startswith("..")], targets
    assert "http://" not in README and "https://" not in README
    for t in targets:
        assert (ROOT / t.split("#")[0]).exists(), f"README links {t}, which is not in the repository"


def test_rule_b_by_hand():
    row = lambda c, d, t: {"collision_rate": c, "completion_rate": d, "completion_time_mean": t}  # noqa: E731
    means = {"robust-ra": row(0.01, 0.95, 2.0), "marginal-ra": row(0.01, 0.96, 1.95), "slide": row(0.02, 0.95, 1.9)}
    assert check_rules(means) == {"A": True, "B": True, "C": False}
    means["slide"] = row(0.026, 0.95, 1.9)  # 1.6 points more collisions than Robust-RA: B fails
    assert check_rules(means)["B"] is False
    means["slide"] = row(0.02, 0.94, 1.9)  # completes less often than Robust-RA
    assert check_rules(means)["B"] is False
    means["nosafety"] = row(0.1, 0.9, 1.8)  # any faster method in the table: B fails
    means["slide"] = row(0.02, 0.95, 1.9)
    assert check_rules(means)["B"] is False
    assert check_rules({"slide": row(0, 1, 1)}) == {"A": None, "B": None, "C": None}


def test_readme_reproduction_summary_is_the_reports():
    """The README's 'what reproduces' lines are docs/reproduction.md's Summary, which that report's
    script computes from the committed results (tests/test_reproduction_doc.py checks the report)."""
    report = (ROOT / "docs" / "reproduction.md").read_text()
    m = re.search(r"## Summary\n\n(.*?)\n\n## ", report, re.S)
    assert m, "docs/reproduction.md lacks its Summary section"
    summary = block("reproduction")
    assert summary == m.group(1).strip()
    assert len(summary.splitlines()) <= 10
