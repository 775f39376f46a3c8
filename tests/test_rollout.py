"""The rollout engine (slide.rollout) against a per-trial brute-force loop on a toy line system, and
the rule that its step-and-terminate bookkeeping is written once (read from the source with `ast`)."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
import torch

from slide.rollout import Episodes, episode_events, rollout

ROOT = Path(__file__).resolve().parents[1]


def line_system(speeds: torch.Tensor):
    """x (B, 1) moves by its trial's speed each step; it collides past 5 (g = x - 5 > 0) and reaches
    below -3 or in the band [2, 2.5] (l = min(x + 3, dist to the band) <= 0)."""

    def step(k, x, active):
        return x + speeds[:, None]

    def margins(x):
        p = x[:, 0]
        band = torch.maximum(2.0 - p, p - 2.5)
        return p - 5.0, torch.minimum(p + 3.0, band)

    return step, margins


def brute_force(x0: float, speed: float, steps: int, check_start: bool):
    """(collision, completion, end_step, final x) of one trial, by a plain Python loop."""
    x = x0
    if check_start:
        if x - 5 > 0:
            return True, False, 0, x
        if min(x + 3, max(2 - x, x - 2.5)) <= 0:
            return False, True, 0, x
    for k in range(steps):
        x = x + speed
        if x - 5 > 0:
            return True, False, k + 1, x
        if min(x + 3, max(2 - x, x - 2.5)) <= 0:
            return False, True, k + 1, x
    return False, False, steps, x


@pytest.mark.parametrize("check_start", [False, True])
def test_each_trial_ends_as_a_per_trial_loop_says(check_start):
    rng = np.random.default_rng(0)
    x0 = torch.tensor(rng.uniform(-4, 6, 400), dtype=torch.float64)[:, None]
    speeds = torch.tensor(rng.choice([-0.7, -0.3, 0.0, 0.25, 0.6, 1.3], 400), dtype=torch.float64)
    step, margins = line_system(speeds)
    ep, x = rollout(x0.clone(), 12, step, margins, check_start=check_start)
    for i in range(400):
        c, r, e, xf = brute_force(float(x0[i, 0]), float(speeds[i]), 12, check_start)
        assert (bool(ep.collision[i]), bool(ep.completion[i]), int(ep.end_step[i])) == (c, r, e), i
        assert float(x[i, 0]) == pytest.approx(xf, abs=1e-12)  # held at its end
        assert bool(ep.active[i]) == (not c and not r)


def test_a_collision_and_a_reach_at_the_same_step_is_a_collision_and_a_nan_margin_is_one_too():
    active = torch.tensor([True, True, True, False, True])
    failure = torch.tensor([0.1, -0.1, float("nan"), 1.0, 0.0])
    target = torch.tensor([-1.0, -1.0, -1.0, -1.0, 0.0])
    hit, reached = episode_events(failure, target, active)
    assert hit.tolist() == [True, False, True, False, False]
    assert reached.tolist() == [False, True, False, False, True]  # g = 0 is not a collision; l = 0 is a reach


def test_it_stops_once_no_trial_runs_and_records_every_step_it_ran():
    speeds = torch.tensor([1.0, 1.5], dtype=torch.float64)
    step, margins = line_system(speeds)
    seen, calls = [], []

    def counted(k, x, active):
        calls.append((k, active.tolist()))
        return step(k, x, active)

    ep, _ = rollout(torch.zeros(2, 1, dtype=torch.float64), 50, counted, margins, record=lambda k, x: seen.append(k))
    # the first reaches the band at x = 2 (step 2); the second passes it (1.5, 3, 4.5) and collides at 6 (step 4)
    assert ep.end_step.tolist() == [2, 4] and ep.completion.tolist() == [True, False] and ep.collision[1]
    assert calls == [(0, [True, True]), (1, [True, True]), (2, [False, True]), (3, [False, True])]
    assert seen == [1, 2, 3, 4]


def test_a_fixed_horizon_without_margins_runs_every_step():
    speeds = torch.tensor([10.0], dtype=torch.float64)
    step, _ = line_system(speeds)
    ep, x = rollout(torch.zeros(1, 1, dtype=torch.float64), 7, step)
    assert float(x[0, 0]) == 70.0 and ep.active.all() and ep.end_step.tolist() == [7]


def test_episodes_start_running_until_the_horizon():
    ep = Episodes.start(3, 9)
    assert ep.active.all() and not ep.collision.any() and not ep.completion.any() and ep.end_step.tolist() == [9] * 3


# --- written once ---
LOOP_USERS = (
    "comparisons/evaluate.py",
    "comparisons/verify.py",
    "slide/reach_avoid/leaderboard.py",
    "slide/data.py",
)


def test_the_termination_bookkeeping_is_written_once():
    """Outside slide/rollout.py no product module clears a running mask (`active &= ~...`) or compares a
    failure margin to end a trial; the multi-step rollouts call the engine."""
    offenders = []
    for path in sorted(p for pkg in ("safefilters", "slide", "comparisons") for p in (ROOT / pkg).rglob("*.py")):
        if path.relative_to(ROOT).as_posix() == "slide/rollout.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if (
                isinstance(node, ast.AugAssign)
                and isinstance(node.op, ast.BitAnd)
                and isinstance(node.value, ast.UnaryOp)
                and isinstance(node.value.op, ast.Invert)
            ):
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not offenders, offenders
    for rel in LOOP_USERS:
        tree = ast.parse((ROOT / rel).read_text())
        calls = {n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
        assert "rollout" in calls, f"{rel} does not run its rollout through slide.rollout"
