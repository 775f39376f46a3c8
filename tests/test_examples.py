"""The shipped examples run as a user runs them, from the repository root with their arguments: the
torch-free one as a subprocess (exit status 0), the others in this process as `__main__` (a fresh
interpreter would spend most of their time importing torch again), their stdout checked."""

import os
import random
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def test_bring_your_own_robot_runs_and_every_filter_keeps_the_disc_clear():
    out = subprocess.run(
        [sys.executable, "examples/bring_your_own_robot.py"], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    lines = {
        line.split(" closest clearance ")[0].strip(): line for line in out.stdout.splitlines() if "closest" in line
    }
    assert set(lines) == {"none (box only)", "SSA", "CBF-QP then box", "HOCBF"}
    clearance = {name: float(line.split("clearance ")[1].split(" m")[0]) for name, line in lines.items()}
    assert clearance["none (box only)"] < 0  # the nominal controller drives through the disc
    assert all(clearance[name] > 0 for name in ("SSA", "CBF-QP then box", "HOCBF"))


def run_example(name: str, *args: str, monkeypatch, capsys) -> str:
    """Run examples/NAME as `python examples/NAME ARGS` from the repository root does (its folder
    first on sys.path, sys.argv its command line), in this process; its stdout (an exception or a
    non-zero exit fails the test). The global random generators it seeds are restored after."""
    monkeypatch.chdir(ROOT)
    monkeypatch.syspath_prepend(str(ROOT / "examples"))
    monkeypatch.setattr(sys, "argv", [f"examples/{name}", *args])
    capsys.readouterr()
    states = np.random.get_state(), random.getstate()  # noqa: NPY002  (the legacy global one is what it seeds)
    with torch.random.fork_rng(devices=[]):
        try:
            runpy.run_path(str(ROOT / "examples" / name), run_name="__main__")
        except SystemExit as e:
            assert e.code in (None, 0), f"examples/{name} exited with {e.code}"
        finally:
            np.random.set_state(states[0])  # noqa: NPY002
            random.setstate(states[1])
    return capsys.readouterr().out


def test_wrap_a_controller_prints_a_report_per_step(monkeypatch, capsys):
    out = run_example("wrap_a_controller.py", "--quick", monkeypatch=monkeypatch, capsys=capsys).splitlines()
    steps = [line for line in out if line.startswith("t=")]
    assert len(steps) == 5 and all(line.count("phi=") == 2 for line in steps)  # 2 episodes, 5 steps
    assert out[-1].startswith("the SSA intervened on ") and out[-1].endswith(" of 10 steps; collisions: 0")


def test_chain_filters_reports_each_stage(monkeypatch, capsys):
    out = run_example("chain_filters.py", "--quick", monkeypatch=monkeypatch, capsys=capsys)
    assert [line.split()[0] for line in out.splitlines()[:3]] == ["ssa", "effort", "box"]
    assert "any stage intervened on" in out


def test_deploy_shipped_policy_runs_closed_loop_steps(monkeypatch, capsys):
    out = run_example("deploy_shipped_policy.py", "--quick", monkeypatch=monkeypatch, capsys=capsys).splitlines()
    assert sum(line.startswith("t=") for line in out) >= 1
    assert [line.split(":")[0] for line in out[-2:]] == ["episode 0", "episode 1"]


@pytest.mark.slow
def test_train_quick_policy_trains_exports_and_deploys(monkeypatch, capsys):
    out = run_example("train_quick_policy.py", "--quick", monkeypatch=monkeypatch, capsys=capsys)
    assert "trained robust-ra and exported it" in out and "slide evaluate --methods robust-ra --policy-dir" in out


@pytest.mark.slow
def test_gym_sb3_trains_sac_inside_the_safety_filter(monkeypatch, capsys):
    """60 environment steps, SAC's updates from step 30 on (GYM_SB3_STEPS=N for more: 150 before, the
    example's --quick is 300)."""
    pytest.importorskip(
        "stable_baselines3", reason="stable-baselines3 is not installed (pip install stable-baselines3)"
    )
    steps = os.environ.get("GYM_SB3_STEPS", "60")
    out = run_example("gym_sb3.py", "--quick", "--steps", steps, monkeypatch=monkeypatch, capsys=capsys)
    assert out.startswith(f"{steps} steps: the SSA intervened on ")
