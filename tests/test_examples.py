"""The shipped examples run as a user runs them: a subprocess from the repository root, exit status 0."""

import subprocess
import sys
from pathlib import Path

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
