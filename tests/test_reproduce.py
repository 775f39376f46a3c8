"""`slide reproduce` end to end at a tiny size: every artefact appears, and its Table I rows are what
`slide evaluate` computes on the same trials (determinism itself: tests/test_evaluate.py). The closed
loops run in this process (`workers=1`): spawned workers would each import torch and load the
policies again, and that runs in other processes give the same outcomes bit for bit is
tests/test_parallel.py's check."""

import json
import os
from dataclasses import replace

import pytest

from comparisons.orchestration.reproduce import reproduce
from comparisons.reports.tables import evaluate_methods
from slide.scene import Scene

TABLES = [
    "table1_closed_loop.md",
    "table1_closed_loop.json",
    "ood_all_methods.md",
    "table4_ood_humans.json",
    "table2_prediction_error.json",
    "table3_control_bounds.json",
]


# Table I's rows here: every kind of method (none, a QP filter, learned policies, the value filter). The
# other filters' rows (ssa-paper, cbf, hocbf, mpsf) go through the same factory and run_jobs as ssa's and
# cost most of the closed loops at this size; their closed loops are tested in test_methods_fuzz, test_cbf,
# test_mpsf and test_parallel. REPRODUCE_TEST_ALL=1 runs all ten rows, and Tables II-III on the full 100
# held-out trajectories.
ROWS = ["nosafety", "ssa", "robust-ra", "marginal-ra", "slide", "slide-filter"]


@pytest.mark.slow
def test_reproduce_writes_every_artefact_and_table1_is_the_evaluators(tmp_path, monkeypatch):
    import comparisons.orchestration.reproduce as module
    import comparisons.reports.prediction_tables as prediction_tables

    if os.environ.get("REPRODUCE_TEST_ALL", "") in ("", "0"):
        monkeypatch.setattr(module, "TABLE1_METHODS", ROWS)
        # Tables II-III on 30 regenerated held-out trajectories, not 100 (their numbers: test_predictors)
        monkeypatch.setattr(prediction_tables, "HELD_OUT", replace(prediction_tables.HELD_OUT, trajectories=30))
    meta = reproduce(str(tmp_path), trials=12, seed=3, progress=False, workers=1)
    produced = {p.name for p in tmp_path.iterdir()}
    assert set(TABLES) <= produced and {"fig3_completion_times.png", "fig5_rollouts.png"} <= produced
    table = json.loads((tmp_path / "table1_closed_loop.json").read_text())
    assert table["trials"] == 12 and table["seed"] == 3 and set(table["methods"]) == set(module.TABLE1_METHODS)
    direct, _ = evaluate_methods(["nosafety", "slide"], "influenceable", 12, 3, Scene(), progress=False)
    for m in ("nosafety", "slide"):
        assert table["methods"][m] == direct["methods"][m], m
    # every method the table leaves out is named with the command that trains it
    for why in meta["skipped"].values():
        assert "slide train-" in why
    stages = {"closed_loop_runs", "table1", "table4", "ood_all_methods", "tables2_3", "figures"}
    assert set(meta["step_wall_time_s"]) == stages and meta["closed_loop_workers"] == 1
