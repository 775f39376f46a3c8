"""`slide reproduce --retrain`: the stage plan, its schedule and the stage runner."""

import time
from pathlib import Path

import pytest

from comparisons.orchestration.graph import LocalBackend, run_graph
from comparisons.orchestration.retrain import plan_stages, run_stages, schedule
from slide import paths


def test_plan_orders_every_stage_after_what_it_needs_and_replaces_the_shipped_artefacts(tmp_path):
    tasks = plan_stages(tmp_path, tmp_path / "data.pt")
    names = [t["id"] for t in tasks]
    assert names == ["data", "predictor-marginal", "predictor-cbp", "robust-ra", "marginal-ra", "slide", "slide-filter"]
    needs = {t["id"]: t["needs"] for t in tasks}
    assert needs["marginal-ra"] == ["predictor-marginal"] and needs["slide"] == ["predictor-cbp"]
    assert all(n in names[: names.index(s)] for s in names for n in needs[s])
    by = {t["id"]: t for t in tasks}
    # the retrain replaces the shipped predictors and policies (the tables read them), and says so explicitly
    assert by["predictor-cbp"]["params"]["out"] == str(paths.predictor_path("cbp"))
    assert by["robust-ra"]["params"]["out"] == str(paths.policy_dir("robust-ra"))
    assert by["robust-ra"]["params"]["overwrite_shipped"] is True
    assert by["robust-ra"]["command"].endswith(f"--out {paths.policy_dir('robust-ra')} --overwrite-shipped")
    assert "--resume" in by["robust-ra"]["resume_command"]
    # library calls: every job is one the graph knows, with the command it stands for in its params
    assert {t["job"] for t in tasks} == {"data", "train-predictor", "train-policy", "calibrate-filter"}
    assert all(t["params"]["command"] == t["command"] for t in tasks)


def _task(tid, job, params, needs=(), cpus=1):
    return {
        "id": tid,
        "job": job,
        "kind": "test",
        "params": params,
        "needs": list(needs),
        "outputs": [],
        "command": f"test {tid}",
        "estimate_s": 1.0,
        "num_cpus": cpus,
        "num_gpus": 0,
    }


def test_schedule_matches_a_hand_computed_timeline():
    def st(tid, needs, est):
        return _task(tid, "x", {}, needs) | {"estimate_s": est}

    tasks = [st("a", [], 10), st("b", ["a"], 5), st("c", [], 30), st("d", ["b"], 1)]
    # a and c start at once; b waits for a (10); d for b (15)
    assert schedule(tasks, jobs=2) == {"a": (0, 10), "c": (0, 30), "b": (10, 15), "d": (15, 16)}
    assert schedule(tasks, jobs=1) == {"a": (0, 10), "b": (10, 15), "c": (15, 45), "d": (45, 46)}


def test_local_backend_runs_each_task_after_its_needs_and_two_at_once(tmp_path):
    """Three tasks in their own processes on two workers: the two sleepers run at once, and `late`,
    which needs both, starts after both have ended."""
    log = tmp_path / "order.txt"
    tasks = [
        _task("slow", "graph_jobs:append", {"file": str(log), "line": "slow", "sleep": 1.0}),
        _task("quick", "graph_jobs:append", {"file": str(log), "line": "quick", "sleep": 1.0}),
        _task("late", "graph_jobs:append", {"file": str(log), "line": "late"}, needs=["slow", "quick"]),
    ]
    tasks = [t | {"cwd": str(tmp_path), "out": str(tmp_path)} for t in tasks]
    runs = {t["id"]: {"status": "queued"} for t in tasks}
    run_graph(tasks, runs, LocalBackend(2, preload=[]), "s", poll_s=0.05)
    rows = {line.split()[0]: line.split()[1:] for line in log.read_text().splitlines()}
    (pid_s, start_s, end_s), (pid_q, start_q, end_q), (pid_l, start_l, _) = (
        (r[0], float(r[1]), float(r[2])) for r in (rows["slow"], rows["quick"], rows["late"])
    )
    assert len({pid_s, pid_q, pid_l}) == 3  # a process each
    assert start_s < end_q and start_q < end_s  # the two sleepers overlapped
    assert start_l >= max(end_s, end_q)
    assert all(r["status"] == "done" and r["command"] == f"test {tid}" for tid, r in runs.items())
    assert (tmp_path / "tasks" / "late.log").read_text().startswith("--- ")


def test_a_failing_stage_stops_the_retrain_and_is_named(tmp_path):
    t0 = time.time()
    tasks = [
        _task("broken", "graph_jobs:fail", {"what": "the stage"}),
        _task("sleeper", "graph_jobs:append", {"file": str(tmp_path / "x"), "line": "x", "sleep": 30}),
        _task("after", "graph_jobs:touch", {"file": str(tmp_path / "after")}, needs=["broken"]),
    ]
    with pytest.raises(RuntimeError, match=r"stage broken failed: ValueError: the stage broke; see .*tasks"):
        run_stages(tasks, 2, tmp_path, LocalBackend(2, preload=[]))
    assert time.time() - t0 < 20  # the sleeper was stopped, not waited for
    assert not (tmp_path / "after").exists() and not (tmp_path / "x").exists()
    assert Path(tmp_path / "tasks" / "broken.log").is_file()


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
