"""`slide sweep` (issue 30): the request's checks, the plan, the report's numbers against independent
computations (scipy's percentile bootstrap, the exact bootstrap distribution, hand-computed paired
differences), and a real (shortened quick) sweep of two methods x two training seeds, uninterrupted in
this process, and on a local Ray killed midway and finished by the same request with the same report."""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from comparisons.manifest import task_file, write_manifest
from comparisons.orchestration.graph import RAY_MISSING, RayBackend
from comparisons.orchestration.request import Request, parse_seeds
from comparisons.orchestration.sweep import open_manifest, plan, progress
from comparisons.reports.headline import check_rules
from comparisons.reports.sweep_report import N_RESAMPLES, aggregate, bootstrap_ci, write_report
from slide.reach_avoid.config import SolverConfig
from slide.reach_avoid.config_io import config_from_dict

ROOT = Path(__file__).resolve().parents[1]


# --- the request ---
def test_seed_ranges():
    assert parse_seeds("0-4") == (0, 1, 2, 3, 4)
    assert parse_seeds("1,2") == (1, 2)
    assert parse_seeds("0-2,7") == (0, 1, 2, 7)
    for bad, words in (
        ("4-0", "goes down"),
        ("a", "non-negative"),
        ("1,1", "twice"),
        ("-1", "non-negative"),
        ("", "non-negative"),
    ):
        with pytest.raises(ValueError, match=words):
            parse_seeds(bad)


def test_bad_requests_fail_in_one_line_naming_what_is_wrong(tmp_path):
    import argparse

    from comparisons.cli import main
    from comparisons.cli.sweep import request_from_args, sweep_args

    parser = argparse.ArgumentParser()
    sweep_args(parser)
    cases = [
        (["--methods", "robust-ra,nosafety"], "unknown 'nosafety'"),
        (["--seeds", "3-1"], "goes down"),
        (["--scene", "moon"], "unknown 'moon'"),
        (["--set", "hiden=3"], "unknown SolverConfig field"),
        (["--set", "seed=3"], "--seeds"),
        (["--human", "sleepy"], "sleepy"),
        (["--preset", "huge"], "unknown solver preset"),
    ]
    for extra, words in cases:
        args = ["--methods", "robust-ra", "--seeds", "0", "--out", str(tmp_path / "x"), *extra]
        with pytest.raises(ValueError, match=words):
            request_from_args(parser.parse_args(args))
        assert main(["sweep", *args]) == 2
    with pytest.raises(ValueError, match="one --scene"):
        Request(("slide",), (0,), scenes=("fast-robot", "viscous"), predictors="paper_results/checkpoints/predictors")


def test_ray_missing_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(ValueError, match=r"pip install '\.\[distributed\]'"):
        RayBackend()
    assert "pip install '.[distributed]'" in RAY_MISSING


def test_ray_backend_asks_ray_for_each_tasks_resources(monkeypatch):
    """RayBackend against a stand-in `ray` module that records the calls: a local Ray with this
    machine's workers and no dashboard, each task a remote `execute` with its CPUs, GPUs, retries (a
    task's own error not retried) and name; wait returns every ready handle once one is; a Ray already
    initialised (a cluster joined by the caller) is left running at close."""
    import types

    from comparisons.orchestration import graph

    calls = []

    class Remote:
        def options(self, **kw):
            calls.append(("options", kw))
            return types.SimpleNamespace(remote=lambda task, session: ("ref", task["id"], session))

    ray = types.SimpleNamespace(
        is_initialized=lambda: bool(calls and calls[0][0] == "preinit"),
        init=lambda **kw: calls.append(("init", kw)),
        remote=lambda f: calls.append(("remote", f)) or Remote(),
        cluster_resources=lambda: {"CPU": 6.0},
        wait=lambda hs, num_returns, timeout: (hs[:num_returns], hs[num_returns:]),
        get=lambda h: {"got": h},
        shutdown=lambda: calls.append(("shutdown", {})),
    )
    monkeypatch.setitem(sys.modules, "ray", ray)
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    b = RayBackend(max_retries=5)
    from comparisons.parallel import default_workers

    assert calls[0] == ("init", {"num_cpus": default_workers(), "include_dashboard": False, "log_to_driver": False})
    assert calls[1] == ("remote", graph.execute) and b.capacity() == 6.0
    task = {"id": "train/x/robust-ra-s0", "num_cpus": 2, "num_gpus": 1}
    h = b.submit(task, "sess")
    assert h == ("ref", "train/x/robust-ra-s0", "sess")
    assert calls[2] == (
        "options",
        {"num_cpus": 2, "num_gpus": 1, "max_retries": 5, "retry_exceptions": False, "name": "train/x/robust-ra-s0"},
    )
    assert b.wait([h, "other"], timeout=1.0) == [h, "other"] and b.result(h) == {"got": h}
    b.close()
    assert calls[-1] == ("shutdown", {})
    calls.clear()
    calls.append(("preinit", {}))
    RayBackend().close()  # joined, not owned: neither initialised nor shut down here
    assert [c[0] for c in calls] == ["preinit", "remote"]


def test_another_request_into_the_same_folder_is_refused_naming_the_difference(tmp_path):
    req = Request(("robust-ra",), (0, 1), preset="quick", trials=8)
    write_manifest(tmp_path, open_manifest(tmp_path, req))
    open_manifest(tmp_path, req)  # the same request: accepted
    with pytest.raises(ValueError, match=r"seeds: \[0, 1\] there, \[0, 1, 2\] now"):
        open_manifest(tmp_path, Request(("robust-ra",), (0, 1, 2), preset="quick", trials=8))


def test_plan_shares_one_set_of_predictors_per_scene(tmp_path):
    req = Request(
        ("robust-ra", "marginal-ra", "slide"),
        (0, 1),
        scenes=("fast-robot", "viscous"),
        preset="quick",
        settings={"failure_penalty": 1.5, "propagate_failure": True},
    )
    tasks = {t["id"]: t for t in plan(req, tmp_path)}
    # the default scene uses the shipped predictors; the other trains data and both predictors once
    assert sorted(k for k in tasks if not k.startswith(("train/", "eval/"))) == [
        "data/viscous",
        "predictor/viscous/cbp",
        "predictor/viscous/marginal",
    ]
    assert len([k for k in tasks if k.startswith("train/")]) == 12
    slide_v = tasks["train/viscous/slide-s1"]
    assert slide_v["needs"] == ["predictor/viscous/cbp"] and tasks["train/viscous/robust-ra-s0"]["needs"] == []
    default = tasks["train/fast-robot/slide-s0"]
    assert "--predictors" not in default["command"] and default["params"]["predictors"] is None
    assert slide_v["params"]["predictors"] == str(tmp_path / "predictors" / "viscous")
    assert (
        " --set failure_penalty=1.5 --set propagate_failure=true --seed 1 --scene viscous --predictors "
        in slide_v["command"]
    )
    assert "--resume" in slide_v["resume_command"] and "--set" not in slide_v["resume_command"]
    # the job is a library call with the command's settings, not a command line to parse
    assert slide_v["job"] == "train-policy" and slide_v["params"]["settings"] == {
        "failure_penalty": 1.5,
        "propagate_failure": True,
        "seed": 1,
        "device": "cpu",
    }
    cfg = config_from_dict(slide_v["config"])
    assert cfg.seed == 1 and cfg.failure_penalty == 1.5 and cfg.total_steps == SolverConfig.quick().total_steps
    assert tasks["eval/viscous/slide-s1"]["needs"] == ["train/viscous/slide-s1"]
    gpu = {t["id"]: t["num_gpus"] for t in plan(Request(("robust-ra",), (0,), device="cuda"), tmp_path)}
    assert gpu == {"train/fast-robot/robust-ra-s0": 1, "eval/fast-robot/robust-ra-s0": 1}
    assert plan(req, tmp_path)[0]["num_gpus"] == 0
    assert req.command("runs/sweeps/x") == (
        "slide sweep --methods robust-ra,marginal-ra,slide --seeds 0,1 --scene fast-robot,viscous --preset quick "
        "--set failure_penalty=1.5 --set propagate_failure=true --eval-seeds 1,2 --trials 1000 --human influenceable "
        "--out runs/sweeps/x"
    )


def test_progress_estimates_the_time_left_from_finished_runs_of_the_same_kind(tmp_path):
    tasks = [t for t in plan(Request(("robust-ra",), (0, 1, 2), preset="quick"), tmp_path) if t["kind"] == "train"]
    runs = {
        tasks[0]["id"]: {"status": "done", "kind": "train", "wall_time_s": 100.0},
        tasks[1]["id"]: {"status": "running", "kind": "train", "started_at": 1000.0},
        tasks[2]["id"]: {"status": "queued", "kind": "train"},
    }
    p = progress(tasks, runs, capacity=2.0, now=1040.0)
    assert (p["done"], p["running"], p["queued"], p["failed"]) == (1, 1, 1, 0)
    assert p["eta_s"] == pytest.approx((60.0 + 100.0) / 2)


class InlineBackend:
    """RayBackend's interface, run at once in this process: a task 'runs' by writing fake outputs
    (eval records of 4 trials); a task named in `fail` raises."""

    def __init__(self, fail=()):
        self.fail, self.order = set(fail), []

    def capacity(self):
        return 2.0

    def submit(self, task, session):
        self.order.append(task["id"])
        if task["id"] not in self.fail:
            for f in task["outputs"]:
                Path(f).parent.mkdir(parents=True, exist_ok=True)
                Path(f).write_text(
                    json.dumps(
                        {
                            "eval_seed": 1,
                            "dt": 0.1,
                            "collision": [0, 0, 1, 0],
                            "completion": [1, 1, 0, 0],
                            "end_step": [20, 30, 5, 150],
                        }
                    )
                )
        return task["id"]

    def wait(self, handles, timeout):
        return handles[:1]

    def result(self, handle):
        if handle in self.fail:
            raise ValueError(f"{handle} broke\nsecond line")
        return {"wall_time_s": 1.0, "commit": "abc", "command": "fake", "host": "here"}

    def close(self):
        pass


def test_the_driver_runs_a_chain_to_the_end_and_a_failure_stops_only_what_needs_it(tmp_path):
    from comparisons.orchestration.sweep import run_sweep

    req = Request(("robust-ra", "slide"), (0,), scenes=("viscous",), preset="quick", trials=4, eval_seeds=(1,))
    b = InlineBackend()
    run_sweep(req, tmp_path / "a", backend=b, log=lambda s: None)  # each task finishes alone, then the next starts
    assert b.order[:2] == ["data/viscous", "train/viscous/robust-ra-s0"] and len(b.order) == 6
    assert (tmp_path / "a" / "report.json").is_file()
    b = InlineBackend(fail={"predictor/viscous/cbp"})
    with pytest.raises(
        ValueError,
        match=r"3 task\(s\) failed: predictor/viscous/cbp, train/viscous/slide-s0, "
        r"eval/viscous/slide-s0 \(see ",
    ):
        run_sweep(req, tmp_path / "b", backend=b, log=lambda s: None)
    runs = json.loads((tmp_path / "b" / "manifest.json").read_text())["runs"]
    assert runs["predictor/viscous/cbp"]["error"] == "ValueError: predictor/viscous/cbp broke"
    assert runs["train/viscous/slide-s0"]["error"] == "needs predictor/viscous/cbp, which failed"
    assert runs["eval/viscous/robust-ra-s0"]["status"] == "done"
    b = InlineBackend()  # the same command again retries what failed and skips what is done
    run_sweep(req, tmp_path / "b", backend=b, log=lambda s: None)
    assert b.order == ["predictor/viscous/cbp", "train/viscous/slide-s0", "eval/viscous/slide-s0"]


def test_a_second_sweep_into_a_busy_folder_is_refused(tmp_path):
    import fcntl

    from comparisons.orchestration.sweep import run_sweep

    tmp_path.joinpath(".lock").touch()
    with open(tmp_path / ".lock") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        with pytest.raises(ValueError, match="another `slide sweep` is running"):
            run_sweep(Request(("robust-ra",), (0,), preset="quick"), tmp_path, backend=InlineBackend())


# --- the report's numbers ---
def test_bootstrap_interval_is_scipys_percentile_bootstrap():
    from scipy.stats import bootstrap

    x = np.array([0.012, 0.031, 0.007, 0.025, 0.019])
    ref = bootstrap(
        (x,),
        np.mean,
        n_resamples=N_RESAMPLES,
        method="percentile",
        confidence_level=0.95,
        rng=np.random.default_rng(0),
        vectorized=True,
    ).confidence_interval
    assert bootstrap_ci(x) == pytest.approx((ref.low, ref.high), abs=1e-12)
    assert bootstrap_ci([0.5]) == (0.5, 0.5) and all(np.isnan(bootstrap_ci([np.nan])))


def test_bootstrap_interval_matches_the_exact_bootstrap_distribution():
    """n = 4 seeds: all 4^4 equally likely resamples give the exact distribution of the resampled mean."""
    x = np.array([1.0, 2.0, 4.0, 8.0])
    means = np.sort([np.mean(c) for c in itertools.product(x, repeat=4)])
    cdf = np.arange(1, means.size + 1) / means.size
    exact = means[np.searchsorted(cdf, 0.025)], means[np.searchsorted(cdf, 0.975)]
    lo, hi = bootstrap_ci(x, n_resamples=200_000)
    assert lo == pytest.approx(exact[0], abs=0.26) and hi == pytest.approx(exact[1], abs=0.26)  # one grid step


def _fake_sweep(folder: Path, rng: np.random.Generator) -> dict:
    """A finished sweep's folder without training: a manifest and random per-trial eval records."""
    req = Request(("robust-ra", "marginal-ra", "slide"), (0, 1, 2), preset="quick", trials=50)
    write_manifest(folder, open_manifest(folder, req) | {"command": "slide sweep (fake)"})
    trials = {}
    for m, s, e in itertools.product(req.methods, req.seeds, req.eval_seeds):
        u = rng.random(50)
        col, comp = u < 0.05, u > 0.1
        end = rng.integers(10, 60, 50)
        trials[m, s, e] = (col, comp, end)
        rec = {
            "eval_seed": e,
            "dt": 0.1,
            "collision": col.astype(int).tolist(),
            "completion": comp.astype(int).tolist(),
            "end_step": end.tolist(),
        }
        path = folder / "runs" / "fast-robot" / f"{m}-s{s}" / f"eval-s{e}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(rec))
    return trials


def test_aggregation_against_a_hand_computation(tmp_path):
    trials = _fake_sweep(tmp_path, np.random.default_rng(3))
    sc = aggregate(tmp_path)["scenes"]["fast-robot"]
    methods, seeds = ("robust-ra", "marginal-ra", "slide"), (0, 1, 2)
    by_hand = {}
    for m in methods:
        for s in seeds:
            col = np.r_[trials[m, s, 1][0], trials[m, s, 2][0]]
            comp = np.r_[trials[m, s, 1][1], trials[m, s, 2][1]]
            end = np.r_[trials[m, s, 1][2], trials[m, s, 2][2]]
            by_hand[m, s] = {
                "collision_rate": col.mean(),
                "completion_rate": comp.mean(),
                "timeout_rate": 1 - col.mean() - comp.mean(),  # disjoint here: col < 0.05 < 0.1 < comp
                "completion_time_mean": (end[comp] * 0.1).mean(),
            }
            for k, v in by_hand[m, s].items():
                assert sc["methods"][m]["per_seed"][str(s)][k] == pytest.approx(v)
        for k in by_hand[m, 0]:
            vals = [by_hand[m, s][k] for s in seeds]
            pooled = sc["methods"][m]["pooled"][k]
            assert pooled["mean"] == pytest.approx(np.mean(vals))
            assert (pooled["lo"], pooled["hi"]) == pytest.approx(bootstrap_ci(vals))
    # paired differences: slide minus robust-ra... as listed: robust-ra - slide, on trials both complete
    d = sc["paired_time_differences"]["robust-ra - slide"]
    for s in seeds:
        diffs = []
        for e in (1, 2):
            both = trials["robust-ra", s, e][1] & trials["slide", s, e][1]
            diffs += list((trials["robust-ra", s, e][2][both] - trials["slide", s, e][2][both]) * 0.1)
        assert d["per_seed"][str(s)]["pairs"] == len(diffs)
        assert d["per_seed"][str(s)]["mean_s"] == pytest.approx(np.mean(diffs))
    assert d["pooled"]["mean"] == pytest.approx(np.mean([d["per_seed"][str(s)]["mean_s"] for s in seeds]))
    for s in seeds:
        assert sc["rules"]["per_seed"][str(s)] == check_rules({m: by_hand[m, s] for m in methods})
    assert sc["rules"]["pooled"] == check_rules(
        {m: {k: np.mean([by_hand[m, s][k] for s in seeds]) for k in by_hand[m, 0]} for m in methods}
    )


def test_sweep_report_regenerates_byte_identical_json(tmp_path):
    from comparisons.cli import main

    _fake_sweep(tmp_path, np.random.default_rng(4))
    assert main(["sweep-report", str(tmp_path)]) == 0
    first = (tmp_path / "report.json").read_bytes()
    assert main(["sweep-report", str(tmp_path)]) == 0
    assert (tmp_path / "report.json").read_bytes() == first
    assert "| **SLIDE** | pooled (3) |" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "report.png").stat().st_size > 0
    with pytest.raises(FileNotFoundError, match="no sweep"):
        write_report(tmp_path / "nothing")


# --- a real sweep: uninterrupted in this process, then as `slide sweep` on a local Ray, killed and finished ---
# The quick preset made shorter: 50 gradient steps over the three phases (one alternating cycle) with a
# checkpoint every 10, so a training has mid-training checkpoints to be killed after, and one evaluation seed
# (an evaluation's cost is its episodes' steps, about the same for 8 trials as for 1), one method (Robust-RA:
# the sweep treats every method alike; the report's method comparison is checked on a hand computation above).
# SWEEP_TEST_FULL=1 runs the full size instead: Robust-RA and SLIDE with the quick preset as it is (100 steps,
# a checkpoint every 40) at evaluation seeds 1, 2.
FULL = os.environ.get("SWEEP_TEST_FULL", "") not in ("", "0")
SHORT = {"pretrain_robot_steps": 20, "pretrain_adversary_steps": 10, "alternate_steps": 20, "checkpoint_every": 10}
SWEEP = Request(
    ("robust-ra", "slide") if FULL else ("robust-ra",),
    (0, 1),
    preset="quick",
    settings={} if FULL else SHORT,
    trials=8,
    eval_seeds=(1, 2) if FULL else (1,),
)
TASKS = 2 * len(SWEEP.methods) * len(SWEEP.seeds)  # a training and an evaluation per method and seed


@contextlib.contextmanager
def _at(folder: Path):
    """Work in `folder` (the shipped predictors are found from the repository root), then back."""
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(cwd)


class InProcessBackend(InlineBackend):
    """RayBackend's interface, each task run at once in this process by comparisons.orchestration.sweep.execute (what a
    Ray worker runs); this process's torch threads, OMP_NUM_THREADS and working directory are restored."""

    def __init__(self):
        super().__init__()
        self.results = {}

    def submit(self, task, session):
        import torch

        from comparisons.orchestration.graph import execute

        threads, omp = torch.get_num_threads(), os.environ.get("OMP_NUM_THREADS")
        try:
            with _at(Path.cwd()):
                self.results[task["id"]] = execute(task, session)
        except Exception as e:  # the driver meets it in result(), as it would a Ray task's
            self.results[task["id"]] = e
        finally:
            torch.set_num_threads(threads)
            if omp is None:
                os.environ.pop("OMP_NUM_THREADS", None)
            else:
                os.environ["OMP_NUM_THREADS"] = omp
        return task["id"]

    def result(self, handle):
        r = self.results.pop(handle)
        if isinstance(r, Exception):
            raise r
        return r


@pytest.fixture(scope="module")
def straight_sweep(tmp_path_factory):
    """SWEEP uninterrupted, its tasks run in this process: one process and no Ray to start; the killed
    sweep, whose first session ran on Ray, ending with this report also shows that the report does not
    depend on the executor."""
    from comparisons.orchestration.sweep import run_sweep

    out = tmp_path_factory.mktemp("sweep-straight")
    with _at(ROOT):
        run_sweep(SWEEP, out, backend=InProcessBackend(), log=lambda s: None)
    return out


@pytest.mark.xdist_group("ray-sweep")  # one worker runs the three: the straight sweep once
@pytest.mark.slow
def test_quick_sweep_trains_evaluates_and_aggregates_its_methods_by_two_seeds(straight_sweep):
    man = json.loads((straight_sweep / "manifest.json").read_text())
    assert man["progress"]["done"] == man["progress"]["total"] == TASKS
    assert all(r["status"] == "done" and r["wall_time_s"] > 0 and r["commit"] for r in man["runs"].values())
    last = SWEEP.methods[-1]
    train = man["runs"][f"train/fast-robot/{last}-s1"]
    assert train["command"].startswith(f"slide train-policy --method {last} --preset quick ")
    assert " --seed 1 " in train["command"] and all(
        f"--set {k}={v} " in train["command"] for k, v in SWEEP.settings.items()
    )
    assert config_from_dict(train["config"]).seed == 1
    meta = json.loads((straight_sweep / f"runs/fast-robot/{last}-s1/export/meta.json").read_text())
    solver = config_from_dict(meta["config"]["solver"])
    assert solver.seed == 1 and meta["grad_steps"] == meta["schedule_steps"]
    assert all(getattr(solver, k) == v for k, v in SWEEP.settings.items())  # the settings reach training
    rep = json.loads((straight_sweep / "report.json").read_text())
    sc = rep["scenes"]["fast-robot"]
    assert set(sc["methods"]) == set(SWEEP.methods) and not rep["missing"]
    for m in sc["methods"].values():
        assert set(m["per_seed"]) == {"0", "1"}
        assert all(r["trials"] == 8 * len(SWEEP.eval_seeds) for r in m["per_seed"].values())
        r = m["per_seed"]["0"]
        assert r["collision_rate"] + r["completion_rate"] + r["timeout_rate"] == pytest.approx(1.0)
    assert "wall_time" not in json.dumps(rep)


@pytest.mark.xdist_group("ray-sweep")  # one worker runs the three: the straight sweep once
@pytest.mark.slow
def test_an_evaluation_task_evaluates_each_seed_it_lacks_and_keeps_each_trial(straight_sweep, tmp_path):
    """An eval task of two seeds whose first seed's record exists (as after a kill between the two)
    evaluates the second only; its record holds each trial, and the rates of the summary are their means."""
    req = Request(("robust-ra",), (0,), preset="quick", settings=SWEEP.settings, trials=4, eval_seeds=(1, 2))
    task = next(t for t in plan(req, tmp_path) if t["kind"] == "eval")
    shutil.copytree(straight_sweep / "runs/fast-robot/robust-ra-s0/export", task["params"]["export"])
    first, second = map(Path, task["outputs"])
    first.write_text("the first seed's record")
    backend = InProcessBackend()
    with _at(ROOT):
        backend.result(backend.submit(task, "session"))
    assert first.read_text() == "the first seed's record"
    rec = json.loads(second.read_text())
    assert (rec["eval_seed"], rec["trials"], rec["method"]) == (2, 4, "robust-ra")
    col, comp, end = (np.array(rec[k]) for k in ("collision", "completion", "end_step"))
    assert col.shape == comp.shape == end.shape == (4,) and not np.any(col & comp)
    assert rec["summary"]["collision_rate"] == pytest.approx(col.mean())
    assert rec["summary"]["completion_rate"] == pytest.approx(comp.mean())


# the Ray run starts a local Ray (tens of seconds here): SWEEP_TEST_RAY=1 adds it; RayBackend's use of
# Ray's API is checked against a stand-in in test_ray_backend_asks_ray_for_each_tasks_resources
KILL_BACKENDS = ["local"] + (["ray"] if os.environ.get("SWEEP_TEST_RAY") == "1" else [])


@pytest.mark.xdist_group("ray-sweep")  # one worker runs the three: the straight sweep once
@pytest.mark.slow
@pytest.mark.parametrize("backend", KILL_BACKENDS)
def test_a_killed_sweep_finishes_with_the_same_report(backend, straight_sweep, tmp_path, monkeypatch):
    """`slide sweep` (on one worker: the local backend's one process at a time, or its own local Ray on
    the one core it is given) loses a worker mid-training: the backend retries its task, which resumes
    from the checkpoint the killed attempt wrote. Once a training run has finished the sweep is killed,
    its whole process group with its workers in it, and that run's export marker removed too (as if
    killed between its last checkpoint and its export); the same request again (its tasks run in this
    process) resumes from the checkpoints and ends with the report of the uninterrupted sweep, byte for
    byte."""
    if backend == "ray":
        pytest.importorskip("ray")
    from comparisons.orchestration.sweep import run_sweep

    out = tmp_path / "sweep"
    local = ["--backend", "local", "--workers", "1"] if backend == "local" else []
    cmd = [sys.executable, "-m", "comparisons.cli", *shlex.split(SWEEP.command(out))[1:], *local]
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    killed: list = []
    since, stop = time.time(), threading.Event()
    watcher = threading.Thread(target=_kill_a_worker_mid_training, args=(out, since, killed, stop), daemon=True)
    with open(tmp_path / "first.log", "w") as first:
        proc = subprocess.Popen(cmd, cwd=ROOT, start_new_session=True, stdout=first, stderr=subprocess.STDOUT)
    if backend == "ray" and hasattr(os, "sched_setaffinity"):  # one core, so its Ray has one CPU: one worker
        os.sched_setaffinity(proc.pid, {max(os.sched_getaffinity(0))})  # long before the sweep starts Ray
    exports = out / "runs" / "fast-robot"
    watcher.start()
    try:
        deadline = time.time() + 600
        while not (killed and _attempts(out, killed[0]) >= 2 and list(exports.glob("*/export/meta.json"))):
            assert proc.poll() is None, f"the sweep ended before it could be interrupted:\n{_tail(tmp_path)}"
            assert time.time() < deadline, f"no worker killed and training finished in 600 s:\n{_tail(tmp_path)}"
            time.sleep(0.1)
    finally:
        stop.set()
        watcher.join(10)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    workers = [json.loads(m.read_text())["pid"] for m in (out / "tasks").glob("*.started.json")]
    assert _all_end(workers, 60), "a worker of the killed sweep still runs a minute after it"
    # the backend ran the killed task again and it resumed the checkpoint (its log shows both attempts)
    heads = [line for line in task_file(out, killed[0], ".log").read_text().splitlines() if line.startswith("--- ")]
    assert len(heads) >= 2 and "--resume" in heads[-1] and "--resume" not in heads[0]
    finished = list(exports.glob("*/export/meta.json"))
    assert finished and not (out / "report.json").exists()
    run = finished[0].parent.parent.name
    finished[0].unlink()
    man = json.loads((out / "manifest.json").read_text())
    assert man["progress"]["done"] < TASKS
    one_cpu = backend == "local" or hasattr(os, "sched_setaffinity")
    assert man["sessions"][0]["cpus"] == (1.0 if one_cpu else os.cpu_count())
    with _at(ROOT):
        run_sweep(SWEEP, out, backend=InProcessBackend(), log=lambda s: None)
    man = json.loads((out / "manifest.json").read_text())
    assert " --resume " in man["runs"][f"train/fast-robot/{run}"]["command"]
    assert len(man["sessions"]) == 2 and man["progress"]["done"] == TASKS
    assert (out / "report.json").read_bytes() == (straight_sweep / "report.json").read_bytes()


def _attempts(out: Path, task_id: str) -> int:
    """How many attempts of a task have started (the header lines of its log)."""
    log = task_file(out, task_id, ".log")
    return sum(line.startswith("--- ") for line in log.read_text().splitlines()) if log.is_file() else 0


def _tail(folder: Path) -> str:
    return "\n".join((folder / "first.log").read_text().splitlines()[-20:])


def _all_end(pids: list[int], timeout: float) -> bool:
    """Whether every one of `pids` has ended (a zombie has) within `timeout` seconds."""
    deadline = time.time() + timeout
    while any(map(_running, pids)):
        if time.time() > deadline:
            return False
        time.sleep(0.1)
    return True


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
        stat = Path(f"/proc/{pid}/stat")
        return not stat.exists() or stat.read_text().rsplit(")", 1)[-1].split()[0] != "Z"
    except (ProcessLookupError, FileNotFoundError):
        return False


def _mid_training(out: Path, marker: Path, since: float, total: int) -> int | None:
    """The worker pid of the training task of `marker` if its attempt started after `since` has written
    a checkpoint and not yet reached step `total` (nor its export); else None."""
    run = out / "runs" / "fast-robot" / marker.name.split("__")[-1].removesuffix(".started.json")
    try:
        info = json.loads(marker.read_text())
        fresh = (run / "run" / "checkpoint.pt").stat().st_mtime > info["started"] > since
        step = json.loads((run / "run" / "metrics.jsonl").read_text().splitlines()[-1])["grad_steps"]
    except (OSError, ValueError, IndexError, KeyError):  # not written yet, or a line half written
        return None
    # the log record of a step is written before its checkpoint: below `total`, the checkpoint is mid-training
    return info["pid"] if fresh and step < total and not (run / "export" / "meta.json").exists() else None


def _kill_a_worker_mid_training(out: Path, since: float, killed: list, stop: threading.Event) -> None:
    """SIGKILL the worker process of the first training task started after `since` caught between two checkpoints
    (the pid comes from the task's started marker), and append the task's id to `killed`. The worker is
    stopped (SIGSTOP) and the files read again before the kill, so it never lands after the task has
    finished (the backend would then retry whatever the worker ran next, or nothing); one found past its last
    checkpoint by then runs on."""
    total = SWEEP.solver_config(0).total_steps
    while not stop.is_set():
        for marker in sorted((out / "tasks").glob("train__*.started.json")):
            pid = _mid_training(out, marker, since, total)
            if pid is None:
                continue
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGSTOP)
                try:
                    if _mid_training(out, marker, since, total) == pid:
                        os.kill(pid, signal.SIGKILL)
                        killed.append(marker.name.removesuffix(".started.json").replace("__", "/"))
                        return
                finally:
                    if not killed:
                        os.kill(pid, signal.SIGCONT)
        time.sleep(0.02)
