"""`slide reproduce --retrain`: the stage plan, its schedule and the stage runner."""

import sys
from pathlib import Path

import pytest

from comparisons.orchestration.retrain import Stage, plan_stages, run_stages, schedule
from slide import paths


def test_plan_orders_every_stage_after_what_it_needs(tmp_path):
    stages = plan_stages(tmp_path, tmp_path / "data.pt")
    names = [s.name for s in stages]
    assert names == ["data", "predictor-marginal", "predictor-cbp", "robust-ra", "marginal-ra", "slide", "slide-filter"]
    needs = {s.name: s.needs for s in stages}
    assert needs["marginal-ra"] == ["predictor-marginal"] and needs["slide"] == ["predictor-cbp"]
    assert all(n in names[: names.index(s)] for s in names for n in needs[s])
    assert "--resume" not in stages[3].argv  # nothing to resume in a fresh run folder
    # the retrain replaces the shipped policies, and says so explicitly
    assert stages[3].argv[-3:] == ["--out", str(paths.policy_dir("robust-ra")), "--overwrite-shipped"]


def test_schedule_matches_a_hand_computed_timeline():
    st = [Stage("a", [], [], 10), Stage("b", [], ["a"], 5), Stage("c", [], [], 30), Stage("d", [], ["b"], 1)]
    got = schedule(st, jobs=2)
    # a and c start at once; b waits for a (10); d for b (15)
    assert got == {"a": (0, 10), "c": (0, 30), "b": (10, 15), "d": (15, 16)}
    assert schedule(st, jobs=1) == {"a": (0, 10), "b": (10, 15), "c": (15, 45), "d": (45, 46)}


def test_runner_respects_needs_and_names_a_failing_stage(tmp_path):
    out = tmp_path / "order.txt"
    py = [sys.executable, "-c"]
    append = "import sys; open(sys.argv[1], 'a').write(sys.argv[2] + '\\n')"
    stages = [
        Stage("first", py + [append, str(out), "first"]),
        Stage("second", py + [append, str(out), "second"], ["first"]),
    ]
    times = run_stages(stages, 2, tmp_path / "logs")
    assert out.read_text().split() == ["first", "second"] and set(times) == {"first", "second"}
    with pytest.raises(RuntimeError, match=r"stage broken failed \(exit 3\).*broken\.log"):
        run_stages([Stage("broken", py + ["raise SystemExit(3)"])], 1, tmp_path / "logs")
    assert Path(tmp_path / "logs" / "broken.log").is_file()


def test_filter_threshold_rule_takes_the_least_intervening_safe_enough_threshold():
    from comparisons.calibrate_filter import choose_threshold

    sweep = {
        -0.1: {"collision_rate": 0.010},
        0.0: {"collision_rate": 0.012},
        0.1: {"collision_rate": 0.030},
        0.05: {"collision_rate": 0.014},
    }
    assert choose_threshold(sweep, 0.010, 0.005) == (0.05, True)
    assert choose_threshold(sweep, 0.010, 0.001) == (-0.1, True)
    assert choose_threshold(sweep, 0.001, 0.001) == (-0.1, False)
