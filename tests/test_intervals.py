"""Intervals, per-trial results and progress of `slide evaluate`: the Wilson interval against scipy's
binomtest and a hand-computed case, the bootstrap intervals against scipy.stats.bootstrap (one and
two paired samples), the per-trial CSV read back by pandas (or the csv module) against the JSON
summary, Table I's separate intervals file, and progress lines where stderr is not a terminal."""

from __future__ import annotations

import csv
import io
import json
import math
import sys

import numpy as np
import pytest
from scipy.stats import binomtest, bootstrap

import comparisons.progress as progress
from comparisons.cli import main
from comparisons.evaluate import Outcomes, Trials
from comparisons.reports.intervals import outcome_intervals, paired_difference, parse_pairs, wilson_interval
from comparisons.reports.sweep_report import BOOT_SEED, N_RESAMPLES
from comparisons.reports.tables import markdown_table
from comparisons.reports.trials_out import COLUMNS, STATE_COLUMNS, check_trials_out
from slide.scene import Scene

pytestmark = pytest.mark.xdist_group("intervals")  # the module's slide evaluate run made once, on one worker


def scipy_percentile(samples, statistic, paired=False):
    ci = bootstrap(
        samples,
        statistic,
        paired=paired,
        vectorized=True,
        n_resamples=N_RESAMPLES,
        method="percentile",
        rng=np.random.default_rng(BOOT_SEED),
    ).confidence_interval
    return ci.low, ci.high


# --- the intervals ---
def test_wilson_is_scipys_and_the_hand_computed_case():
    k = np.array([0, 1, 3, 12, 50, 99, 100, 0, 7])
    n = np.array([100, 100, 10, 1000, 100, 100, 100, 1, 7])
    lo, hi = wilson_interval(k, n)
    for i in range(k.size):
        ref = binomtest(int(k[i]), int(n[i])).proportion_ci(confidence_level=0.95, method="wilson")
        assert (lo[i], hi[i]) == pytest.approx((ref.low, ref.high), abs=1e-12), (k[i], n[i])
    # 3 of 10 by hand: z = 1.959964, p = 0.3, (p + z²/20 ± z sqrt(p(1-p)/10 + z²/400)) / (1 + z²/10)
    z = 1.959963984540054
    centre, half = (0.3 + z**2 / 20) / (1 + z**2 / 10), z * math.sqrt(0.021 + z**2 / 400) / (1 + z**2 / 10)
    assert (lo[2], hi[2]) == pytest.approx((centre - half, centre + half), abs=1e-12)
    assert (lo[2], hi[2]) == pytest.approx((0.1078, 0.6032), abs=1e-4)  # the published 3/10 interval
    assert lo[0] == 0.0 and hi[6] == 1.0
    for bad in ((5, 4), (-1, 4), (1, 0)):
        with pytest.raises(ValueError, match="successes <= n"):
            wilson_interval(*bad)
    with pytest.raises(ValueError, match="integer counts"):
        wilson_interval(0.5, 4)
    with pytest.raises(ValueError, match="level"):
        wilson_interval(1, 4, level=1.5)


def outcomes(collision, completion, end_step, interventions=None) -> Outcomes:
    c = np.asarray(collision, bool)
    return Outcomes(c, np.asarray(completion, bool), np.asarray(end_step), np.zeros(c.size, int), interventions)


def test_outcome_intervals_match_scipy_on_hand_made_outcomes():
    rng = np.random.default_rng(3)
    col = rng.random(200) < 0.1
    comp = ~col & (rng.random(200) < 0.9)
    end = rng.integers(5, 150, 200)
    iv = outcome_intervals(outcomes(col, comp, end), dt=0.1)
    for key, k in (
        ("collision_rate", col.sum()),
        ("completion_rate", comp.sum()),
        ("timeout_rate", 200 - col.sum() - comp.sum()),
    ):
        ref = binomtest(int(k), 200).proportion_ci(method="wilson")
        assert iv[key] == pytest.approx({"value": k / 200, "lo": ref.low, "hi": ref.high}, abs=1e-12), key
    times = end[comp] * 0.1
    lo, hi = scipy_percentile((times,), lambda x, axis=-1: x.mean(axis=axis))
    assert iv["completion_time_mean"] == pytest.approx({"value": times.mean(), "lo": lo, "hi": hi}, abs=1e-12)
    assert iv["trials"] == 200 and iv["completed"] == comp.sum()
    none_done = outcome_intervals(outcomes([1, 0], [0, 0], [3, 150]), dt=0.1)["completion_time_mean"]
    assert all(math.isnan(v) for v in none_done.values())


def test_paired_difference_is_scipys_paired_bootstrap():
    rng = np.random.default_rng(5)
    n = 300
    col_a, col_b = rng.random(n) < 0.05, rng.random(n) < 0.08
    comp_a, comp_b = ~col_a, ~col_b & (rng.random(n) < 0.95)
    end_a, end_b = rng.integers(5, 40, n), rng.integers(5, 60, n)
    d = paired_difference(outcomes(col_a, comp_a, end_a), outcomes(col_b, comp_b, end_b), dt=0.1)
    diff = lambda x, y, axis=-1: (x - y).mean(axis=axis)  # noqa: E731
    lo, hi = scipy_percentile((col_a.astype(float), col_b.astype(float)), diff, paired=True)
    assert d["collision_rate"] == pytest.approx({"value": col_a.mean() - col_b.mean(), "lo": lo, "hi": hi}, abs=1e-12)
    both = comp_a & comp_b
    ta, tb = end_a[both] * 0.1, end_b[both] * 0.1
    lo, hi = scipy_percentile((ta, tb), diff, paired=True)
    assert d["completion_time_mean"] == pytest.approx({"value": (ta - tb).mean(), "lo": lo, "hi": hi}, abs=1e-12)
    assert d["both_completed"] == both.sum() and d["trials"] == n
    with pytest.raises(ValueError, match="same trials"):
        paired_difference(outcomes([0], [1], [3]), outcomes([0, 0], [1, 1], [3, 3]), 0.1)


def test_pairs_are_checked_against_the_methods():
    assert parse_pairs(["slide,robust-ra"], ["robust-ra", "slide"]) == [("slide", "robust-ra")]
    for bad, words in (("slide", "two different"), ("slide,slide", "two different"), ("slide,ssa", "ssa not in")):
        with pytest.raises(ValueError, match=words):
            parse_pairs([bad], ["robust-ra", "slide"])


def test_markdown_cells_carry_the_intervals():
    results = {
        "methods": {
            "nosafety": {
                "collision_rate": 0.124,
                "completion_rate": 0.876,
                "timeout_rate": 0.0,
                "completion_time_mean": 3.33,
                "completion_time_std": 0.47,
            }
        }
    }
    cell = lambda v, lo, hi: {"value": v, "lo": lo, "hi": hi}  # noqa: E731
    iv = {
        "nosafety": {
            "collision_rate": cell(0.124, 0.1051, 0.1457),
            "completion_rate": cell(0.876, 0.8543, 0.8949),
            "timeout_rate": cell(0.0, 0.0, 0.0038),
            "completion_time_mean": cell(3.33, 3.301, 3.362),
        }
    }
    row = markdown_table(results, None, iv).splitlines()[2]
    assert row == "| NoSafety | 12.4% [10.5, 14.6] | 87.6% [85.4, 89.5] | 0.0% [0.0, 0.4] | 3.33 ± 0.47 [3.30, 3.36] |"
    assert markdown_table(results, None).splitlines()[2] == "| NoSafety | 12.4% | 87.6% | 0.0% | 3.33 ± 0.47 |"


# --- per-trial results from the command line ---
def read_table(path) -> dict[str, np.ndarray]:
    """The CSV as columns: with pandas where installed, else with the csv module."""
    try:
        import pandas as pd
    except ImportError:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        cols = {k: np.array([r[k] for r in rows]) for k in rows[0]}
        for k, v in cols.items():
            if k in ("collision", "completion", "timeout"):
                cols[k] = v == "True"
            elif k not in ("method", "human"):
                cols[k] = np.array([float(x) if x else np.nan for x in v])
        return cols
    df = pd.read_csv(path)
    return {k: df[k].to_numpy() for k in df.columns}


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    out = tmp_path_factory.mktemp("evaluate")
    argv = ["evaluate", "--methods", "nosafety,ssa", "--trials", "24", "--seed", "3", "--out", str(out / "r.json")]
    # one process: that other processes give the same outcomes is tests/test_parallel.py's check
    argv += ["--trials-out", str(out / "trials.csv"), "--paired", "ssa,nosafety", "--workers", "1"]
    assert main(argv) == 0
    return json.loads((out / "r.json").read_text()), read_table(out / "trials.csv")


def test_trials_csv_has_a_row_per_trial_and_method_and_the_summary_rates(evaluated):
    results, t = evaluated
    assert list(t) == list(COLUMNS)
    assert len(t["method"]) == 2 * 24
    assert list(t["method"]) == ["nosafety"] * 24 + ["ssa"] * 24
    assert list(t["trial"]) == list(range(24)) * 2 and set(t["seed"]) == {3} and set(t["human"]) == {"influenceable"}
    starts = Trials.sample(Scene(), 24, 3).states.numpy()
    got = np.stack([t[c] for c in STATE_COLUMNS], axis=1)
    np.testing.assert_array_equal(got[:24], starts)
    np.testing.assert_array_equal(got[24:], starts)  # paired: the same starts for every method
    outcome = np.stack([t["collision"], t["completion"], t["timeout"]], axis=1).astype(int)
    assert (outcome.sum(axis=1) == 1).all()
    for m, row in results["methods"].items():
        rows = t["method"] == m
        assert t["collision"][rows].mean() == row["collision_rate"]
        assert t["completion"][rows].mean() == row["completion_rate"]
        assert t["timeout"][rows].mean() == row["timeout_rate"]
        times = t["completion_time_s"][rows]
        assert np.isnan(times).sum() == (~t["completion"][rows].astype(bool)).sum()
        assert np.nanmean(times) == pytest.approx(row["completion_time_mean"], abs=1e-12)
        assert np.isnan(times).any() or np.nanmax(np.abs(times - t["end_time_s"][rows])) == 0
    assert (t["interventions"][t["method"] == "nosafety"] == 0).all()  # no filter, no intervention
    ssa = t["method"] == "ssa"
    assert (t["fallbacks"][ssa] <= t["interventions"][ssa]).all() and (t["fallbacks"] >= 0).all()
    assert (t["interventions"][ssa] <= t["end_time_s"][ssa] / 0.1 + 1e-9).all()


def test_evaluate_json_holds_intervals_and_the_paired_difference(evaluated):
    results, t = evaluated
    assert set(results["intervals"]["methods"]) == {"nosafety", "ssa"}
    ns = results["intervals"]["methods"]["nosafety"]
    k = int(round(results["methods"]["nosafety"]["collision_rate"] * 24))
    ref = binomtest(k, 24).proportion_ci(method="wilson")
    assert (ns["collision_rate"]["lo"], ns["collision_rate"]["hi"]) == pytest.approx((ref.low, ref.high), abs=1e-12)
    d = results["paired"]["ssa minus nosafety"]
    a, b = t["method"] == "ssa", t["method"] == "nosafety"
    assert d["collision_rate"]["value"] == pytest.approx(t["collision"][a].mean() - t["collision"][b].mean())
    both = t["completion"][a].astype(bool) & t["completion"][b].astype(bool)
    assert d["both_completed"] == both.sum()
    diff = t["completion_time_s"][a][both] - t["completion_time_s"][b][both]
    assert d["completion_time_mean"]["value"] == pytest.approx(diff.mean(), abs=1e-12)


def test_trials_out_paths_are_checked_before_any_work(tmp_path, capsys, monkeypatch):
    import comparisons.reports.tables as tables

    monkeypatch.setattr(tables, "run_closed_loop", lambda *a, **k: pytest.fail("ran before the check"))
    assert main(["evaluate", "--trials", "5", "--trials-out", str(tmp_path / "t.xlsx")]) == 2
    assert "--trials-out" in capsys.readouterr().err
    assert main(["evaluate", "--trials", "5", "--paired", "nosafety,ssa"]) == 2
    assert "ssa not in --methods" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow now raises ImportError
    with pytest.raises(ValueError, match="pandas and pyarrow"):
        check_trials_out(str(tmp_path / "t.parquet"))


def test_parquet_holds_the_same_table_where_pandas_and_pyarrow_are_installed(tmp_path):
    pd = pytest.importorskip("pandas")
    pytest.importorskip("pyarrow")
    argv = ["evaluate", "--methods", "nosafety", "--trials", "6", "--trials-out"]
    assert main(argv + [str(tmp_path / "t.parquet")]) == 0 and main(argv + [str(tmp_path / "t.csv")]) == 0
    pq, cs = pd.read_parquet(tmp_path / "t.parquet"), pd.read_csv(tmp_path / "t.csv")
    pd.testing.assert_frame_equal(pq, cs, check_dtype=False)


@pytest.mark.slow
def test_reproduce_table1_writes_intervals_apart_and_keeps_its_json_rows(tmp_path, evaluated):
    """Table I of `slide reproduce` on the trials `slide evaluate` ran in `evaluated` (24, seed 3): its
    rows are that command's, its intervals Wilson's on the per-trial counts."""
    from comparisons.orchestration.reproduce import Reproduction

    results, t = evaluated
    r = Reproduction(tmp_path, trials=24, seed=3, progress=False)
    r.available = lambda methods: ["nosafety", "ssa"]  # the two cheap methods stand for the table
    r.table1()
    table = json.loads((tmp_path / "table1_closed_loop.json").read_text())
    assert table == {k: results[k] for k in ("human", "trials", "seed", "methods")}  # no interval keys in it
    iv = json.loads((tmp_path / "table1_intervals.json").read_text())
    assert (iv["trials"], iv["seed"], iv["settings"]["level"]) == (24, 3, 0.95)
    for m in ("nosafety", "ssa"):
        k = int(t["completion"][t["method"] == m].sum())
        ref = binomtest(k, 24).proportion_ci(method="wilson")
        want = {"value": k / 24, "lo": ref.low, "hi": ref.high}
        assert iv["methods"][m]["completion_rate"] == pytest.approx(want, abs=1e-12), m
    assert "| NoSafety | " in (tmp_path / "table1_closed_loop.md").read_text()
    assert "] | " in (tmp_path / "table1_closed_loop.md").read_text()  # bracketed intervals in the cells


# --- progress ---
class Clock:
    def __init__(self, step_s: float):
        self.t, self.step_s = 0.0, step_s

    def __call__(self) -> float:
        self.t += self.step_s
        return self.t


def test_progress_lines_every_tenth_or_interval_after_the_delay(monkeypatch):
    monkeypatch.setattr(progress, "PROGRESS", progress.ProgressConfig(fraction=0.1, interval_s=10.0, delay_s=3.0))
    stream = io.StringIO()  # not a terminal
    assert list(progress.progress_steps(100, "job", stream=stream, clock=Clock(0.5))) == list(range(100))
    lines = stream.getvalue().splitlines()
    # 0.5 s a step: the delay passes at step 6; then a line at each tenth (the 10-second one never comes first)
    assert lines[0].startswith("job: 10/100 steps (10%)") and len(lines) == 10
    assert lines[-1].startswith("job: done, 100/100 steps in ")
    slow = io.StringIO()
    list(progress.progress_steps(1000, "slow", stream=slow, clock=Clock(4.0)))  # a tenth takes 400 s: 10 s lines
    assert len(slow.getvalue().splitlines()) > 300
    quick = io.StringIO()
    list(progress.progress_steps(100, "quick", stream=quick, clock=Clock(0.01)))  # 1 s in all: no line
    assert quick.getvalue() == ""
    stopped = io.StringIO()
    for k in progress.progress_steps(100, "stop", stream=stopped, clock=Clock(1.0)):
        if k == 40:
            break
    assert stopped.getvalue().splitlines()[-1].startswith("stop: done, 41/100 steps")
    silent = io.StringIO()
    list(progress.progress_steps(100, "silent", show=False, stream=silent, clock=Clock(5.0)))
    assert silent.getvalue() == ""


def test_evaluate_prints_progress_lines_when_stderr_is_not_a_terminal(capsys, monkeypatch):
    monkeypatch.setattr(progress, "PROGRESS", progress.ProgressConfig(delay_s=0.0))
    assert main(["evaluate", "--methods", "nosafety", "--trials", "4"]) == 0
    err = capsys.readouterr().err.splitlines()  # capsys' stderr is not a terminal
    assert any(line.startswith("nosafety: ") and "steps (" in line for line in err), err
    assert any(line.startswith("nosafety: done") for line in err), err
