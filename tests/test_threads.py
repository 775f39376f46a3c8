"""A training's threads: the default, numpy's BLAS held to one, the count recorded and kept by a
resume (whose networks then equal the uninterrupted run's bit for bit at two threads too)."""

import json
import os
import shutil

import pytest
import torch
from threadpoolctl import threadpool_info

from comparisons.cli import main
from slide.reach_avoid.solver import ReachAvoidSolver
from slide.threads import default_threads, training_threads

# the session's quick Robust-RA run (tests/conftest.py) trained once, on one worker
pytestmark = pytest.mark.xdist_group("quick-robust-run")


def _blas_threads() -> list[int]:
    return [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]


def test_the_default_is_omp_num_threads_else_every_core(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert default_threads() == 3
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert default_threads() == len(os.sched_getaffinity(0))
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv("OMP_NUM_THREADS", bad)
        with pytest.raises(ValueError, match="OMP_NUM_THREADS must be a positive integer"):
            default_threads()


def test_training_threads_set_torch_and_hold_numpy_blas_to_one_then_restore():
    before = _blas_threads()
    assert before, "numpy's BLAS was not found by threadpoolctl"
    torch.set_num_threads(1)
    with training_threads(2):
        assert torch.get_num_threads() == 2
        assert set(_blas_threads()) == {1}
    assert torch.get_num_threads() == 1 and _blas_threads() == before
    with pytest.raises(ValueError, match="threads must be a positive integer"):
        with training_threads(0):
            pass


def test_a_two_thread_run_records_its_count_and_a_resume_keeps_it(tmp_path, monkeypatch, capsys):
    def args(folder, *extra):
        return [
            "train-policy",
            "--method",
            "robust-ra",
            "--quick",
            "--run-dir",
            str(folder / "run"),
            "--out",
            str(folder / "out"),
            *extra,
        ]

    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert main(args(whole, "--threads", "2")) == 0
    meta = json.loads((whole / "out/meta.json").read_text())
    assert meta["threads"] == 2 and meta["command"].endswith("--threads 2")
    assert torch.get_num_threads() == 1  # the caller's count is back

    train = ReachAvoidSolver.train

    def killed_after_step_60(self, **kw):  # the quick preset checkpoints at 40
        def stop(rec):
            if rec["grad_steps"] == 60:
                raise KeyboardInterrupt

        train(self, callback=stop, **kw)

    monkeypatch.setattr(ReachAvoidSolver, "train", killed_after_step_60)
    with pytest.raises(KeyboardInterrupt):
        main(args(cut, "--threads", "2"))
    monkeypatch.setattr(ReachAvoidSolver, "train", train)
    capsys.readouterr()
    resume = ["train-policy", "--method", "robust-ra", "--run-dir", str(cut / "run"), "--resume"]
    assert main(resume + ["--threads", "1"]) == 2
    assert "was started with --threads 2" in capsys.readouterr().err
    assert main(resume) == 0  # OMP_NUM_THREADS says 1 here; the run keeps its 2
    assert json.loads((cut / "out/meta.json").read_text())["threads"] == 2
    nets = [torch.load(f / "out/policy.pt", weights_only=True)["nets"] for f in (whole, cut)]
    assert all(torch.equal(nets[0][n][k], v) for n in nets[1] for k, v in nets[1][n].items())  # bitwise


def test_a_run_started_before_threads_were_recorded_resumes_on_the_old_default_of_one(
    quick_robust_run, tmp_path, monkeypatch
):
    run, out = tmp_path / "run", tmp_path / "out"
    shutil.copytree(quick_robust_run / "run", run)  # a one-thread quick run (conftest's OMP_NUM_THREADS)
    started = json.loads((run / "run.json").read_text())
    assert started["options"]["threads"] == 1
    del started["options"]["threads"]  # as run.json was written before --threads
    (run / "run.json").write_text(json.dumps(started))
    monkeypatch.delenv("OMP_NUM_THREADS")  # the new default would be every core
    argv = ["train-policy", "--method", "robust-ra", "--run-dir", str(run), "--out", str(out), "--resume"]
    assert main([*argv, "--export-only"]) == 0
    assert json.loads((out / "meta.json").read_text())["threads"] == 1
