"""Where a training's wall time goes: `ReachAvoidSolver.time_breakdown` and the export's meta.json.

The parts (act, env, update, evaluate, checkpoint, log, other) must sum to the training's wall time,
and time spent inside one part must be counted in that part, not in "other": each test adds a known
sleep to parts and checks it lands there.
"""

from __future__ import annotations

import json
import time

import pytest
from solver_configs import tiny_config

from comparisons.bench.double_integrator import DoubleIntegratorGame
from slide.reach_avoid import ReachAvoidSolver

PARTS = {"act", "env", "update", "evaluate", "checkpoint", "log", "other"}


class SleepyGame(DoubleIntegratorGame):
    """The double integrator, sleeping `pause` seconds in every step (collection and evaluation)."""

    def __init__(self, pause: float) -> None:
        super().__init__()
        self.pause, self.steps = pause, 0

    def step(self, x, u_r, u_a):
        time.sleep(self.pause)
        self.steps += 1
        return super().step(x, u_r, u_a)

    def config_dict(self) -> dict:
        return {"game": "double integrator", "pause": self.pause}


def _sleepy_save(solver: ReachAvoidSolver, pause: float) -> list[int]:
    """Make every checkpoint of `solver` sleep `pause` seconds first; returns the list of their steps."""
    saves: list[int] = []
    save = solver.save

    def slow_save(path, training_state=True):
        time.sleep(pause)
        saves.append(solver.grad_steps)
        save(path, training_state)

    solver.save = slow_save
    return saves


def test_parts_sum_to_the_wall_time_and_each_sleep_is_counted_in_its_part(tmp_path):
    pause, step_pause = 0.1, 0.001
    game = SleepyGame(step_pause)
    solver = ReachAvoidSolver(game, tiny_config(checkpoint_every=50))
    saves = _sleepy_save(solver, pause)
    update = solver._update
    solver._update = lambda phase: (time.sleep(step_pause), update(phase))
    logged: list[dict] = []
    t0 = time.perf_counter()
    solver.train(
        progress=False, checkpoint_path=tmp_path / "ckpt.pt", callback=lambda r: (time.sleep(pause), logged.append(r))
    )
    elapsed = time.perf_counter() - t0
    split = solver.time_breakdown()

    assert set(split) == PARTS
    assert sum(split.values()) == pytest.approx(solver.wall_time, abs=5e-3)
    assert solver.wall_time <= elapsed  # the split covers train() and nothing outside it
    assert len(saves) == 3 and len(logged) == 4  # steps 50, 100 and the end; every 25 steps
    assert split["checkpoint"] >= 3 * pause
    assert split["log"] >= 4 * pause
    collects = solver.env_steps // solver.cfg.n_envs  # one game step per batched env step
    assert split["env"] >= collects * step_pause
    assert split["update"] >= solver.grad_steps * step_pause
    assert split["evaluate"] >= (game.steps - collects) * step_pause > 0  # leaderboard rollouts step the game too
    assert 0 <= split["other"] < pause  # none of the sleeps went unattributed
    # every log record carries the split so far, which sums to its own wall time
    for rec in logged:
        assert set(rec["time_split_s"]) == PARTS
        assert sum(rec["time_split_s"].values()) == pytest.approx(rec["wall_time_s"], abs=5e-3)


def test_a_resumed_run_keeps_the_split_of_its_checkpoint(tmp_path):
    path = tmp_path / "ckpt.pt"
    first = ReachAvoidSolver(DoubleIntegratorGame(), tiny_config())
    _sleepy_save(first, 0.1)
    first.train(until=50, progress=False, checkpoint_path=path)
    saved = ReachAvoidSolver.resume(path, DoubleIntegratorGame())
    # the checkpoint holds the counts at its own start: its sleep is in neither wall time nor split
    assert saved.time_split["checkpoint"] == pytest.approx(0.0, abs=1e-9)
    assert saved.time_breakdown()["other"] >= 0
    saved.train(progress=False, checkpoint_path=path)
    split = saved.time_breakdown()
    assert saved.wall_time > first.wall_time - first.time_split["checkpoint"]
    assert sum(split.values()) == pytest.approx(saved.wall_time, abs=5e-3)
    assert split["update"] > first.time_split["update"]  # both sessions' gradient steps


def test_the_export_meta_records_the_split_summing_to_its_wall_time(tmp_path, monkeypatch):
    from slide import train_policy as tp

    pause = 0.1
    monkeypatch.setattr(tp, "make_game", lambda *a, **kw: SleepyGame(0.0))
    real_train = ReachAvoidSolver.train

    def train_with_sleepy_saves(self, *a, **kw):
        _sleepy_save(self, pause)
        return real_train(self, *a, **kw)

    monkeypatch.setattr(ReachAvoidSolver, "train", train_with_sleepy_saves)
    tp.train_policy(tp.TrainRun("robust-ra", tmp_path / "run", tmp_path / "out", config=tiny_config(), progress=False))
    meta = json.loads((tmp_path / "out" / "meta.json").read_text())
    split = meta["time_split_s"]
    assert set(split) == PARTS
    # wall_time_s is rounded to 0.1 s, each part to 1 ms
    assert sum(split.values()) == pytest.approx(meta["wall_time_s"], abs=0.05 + len(split) * 5e-4)
    assert split["checkpoint"] >= pause > split["other"] >= 0  # the final checkpoint's sleep
