"""The shipped examples run as a user runs them: a subprocess from the repository root, exit status 0."""

import subprocess
import sys
from pathlib import Path

import pytest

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


def run_example(name: str, *args: str, timeout: int = 600) -> str:
    """Run examples/NAME from the repository root; its stdout (the test fails on a non-zero exit)."""
    out = subprocess.run(
        [sys.executable, f"examples/{name}", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_wrap_a_controller_prints_a_report_per_step():
    out = run_example("wrap_a_controller.py", "--quick").splitlines()
    steps = [line for line in out if line.startswith("t=")]
    assert len(steps) == 5 and all(line.count("phi=") == 2 for line in steps)  # 2 episodes, 5 steps
    assert out[-1].startswith("the SSA intervened on ") and out[-1].endswith(" of 10 steps; collisions: 0")


def test_chain_filters_reports_each_stage():
    out = run_example("chain_filters.py", "--quick")
    assert [line.split()[0] for line in out.splitlines()[:3]] == ["ssa", "effort", "box"]
    assert "any stage intervened on" in out


def test_deploy_shipped_policy_runs_closed_loop_steps():
    out = run_example("deploy_shipped_policy.py", "--quick").splitlines()
    assert sum(line.startswith("t=") for line in out) >= 1
    assert [line.split(":")[0] for line in out[-2:]] == ["episode 0", "episode 1"]


@pytest.mark.slow
def test_train_quick_policy_trains_exports_and_deploys():
    out = run_example("train_quick_policy.py", "--quick")
    assert "trained robust-ra and exported it" in out and "slide evaluate --methods robust-ra --policy-dir" in out


@pytest.mark.slow
def test_gym_sb3_trains_sac_inside_the_safety_filter():
    pytest.importorskip(
        "stable_baselines3", reason="stable-baselines3 is not installed (pip install stable-baselines3)"
    )
    out = run_example("gym_sb3.py", "--quick", "--steps", "150")
    assert out.startswith("150 steps: the SSA intervened on ")
