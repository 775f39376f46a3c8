"""docs/reproduction.md states the numbers of the committed results: a few key ones re-derived here from
the JSONs directly (not through the report script), and the whole document equal to the script's output."""

import importlib.util
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "reproduction.md"


def _json(path: str) -> dict:
    return json.loads((REPO / path).read_text())


@pytest.fixture(scope="module")
def doc() -> str:
    return DOC.read_text()


def test_table1_times_of_the_shipped_policies_are_stated(doc):
    t1 = _json("paper_results/table1_closed_loop.json")["methods"]
    for name, key in (("Robust-RA", "robust-ra"), ("Marginal-RA", "marginal-ra"), ("SLIDE", "slide")):
        assert f"{name} {t1[key]['completion_time_mean']:.2f} s" in doc


def test_table1_intervals_are_stated(doc):
    iv = _json("paper_results/table1_intervals.json")["methods"]["slide"]["completion_time_mean"]
    assert f"SLIDE {iv['value']:.2f} s [{iv['lo']:.2f}, {iv['hi']:.2f}]" in doc


def test_sweep_pooled_times_are_the_mean_over_training_seeds(doc):
    methods = _json("experiments/results/sweep_paper/report.json")["scenes"]["fast-robot"]["methods"]
    for name, key in (("Robust-RA", "robust-ra"), ("Marginal-RA", "marginal-ra"), ("SLIDE", "slide")):
        times = [v["completion_time_mean"] for v in methods[key]["per_seed"].values()]
        assert f"{name} {sum(times) / len(times):.3f} s [{min(times):.3f}, {max(times):.3f}]" in doc


def test_replication_pooled_slide_row_is_the_mean_of_its_six_evaluations(doc):
    rows = [
        _json(f"experiments/results/headline_replication/eval/slide-s{s}_s{e}.json")["methods"]["slide"]
        for s in (3, 4, 5)
        for e in (1, 2)
    ]
    mean = {k: sum(r[k] for r in rows) / 6 for k in rows[0]}
    text = (
        f"SLIDE {100 * mean['collision_rate']:.1f}% / {100 * mean['completion_rate']:.1f}% / "
        f"{100 * mean['timeout_rate']:.1f}% / {mean['completion_time_mean']:.2f} s"
    )
    assert text in doc


def test_predictor_and_gate_numbers_are_stated(doc):
    t2 = _json("paper_results/table2_prediction_error.json")
    fde = (t2["cbp"]["interactive"]["fde"], t2["marginal"]["interactive"]["fde"])
    assert f"CBP {fde[0]:.3f} m against marginal {fde[1]:.3f} m" in doc
    g3 = _json("experiments/results/contested_gate/round2/g3.json")["results"]["contested-wide-near"]
    assert (
        f"{100 * g3['cbp_bound']['collision_rate']:.1f}% inside the bound, "
        f"{100 * g3['full_box']['collision_rate']:.1f}% with the whole box"
    ) in doc
    tube = REPO / "experiments/results/direction_bound/direction_bound.json"
    if tube.is_file():
        t = json.loads(tube.read_text())
        assert f"collides {100 * t['tube']['collision_rate']:.1f}% inside the tube" in doc


def test_summary_for_the_readme_is_at_most_ten_lines(doc):
    section = doc.split("## Summary\n", 1)[1].split("\n## ", 1)[0].strip().splitlines()
    assert 0 < len(section) <= 10


def test_the_document_is_the_report_scripts_current_output(doc):
    spec = importlib.util.spec_from_file_location("reproduction_report", REPO / "experiments/reproduction_report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.render(with_figure=True) == doc, (
        "docs/reproduction.md is stale: run python experiments/reproduction_report.py"
    )
