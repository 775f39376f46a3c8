"""A quick training SIGKILLed at random points and resumed each time ends as an uninterrupted run:
the same exported weights, the same log (each step once), the same recorded command, and no
temporary file left behind.

Each training is its own process running the command line's `main`, forked from a server that has
imported the CLI, the training and torch once (a fresh interpreter spends about 6 s CPU on those
imports before the first step; the kills and resumes need separate processes, not separate imports).
`python -m comparisons.cli` itself is started as a subprocess in tests/test_cli_errors.py."""

import contextlib
import io
import json
import multiprocessing
import os
import random
import signal
import sys
import threading
import time
import traceback
from pathlib import Path

import torch

from comparisons.cli import main

REPO = Path(__file__).resolve().parents[1]
TIMING = ("wall_time_s", "time_split_s")
KILLS = int(os.environ.get("KILL_RESUME_KILLS", "3"))  # CI: 3; the 20 once by hand (research log)
# the quick preset lengthened to 160 gradient steps (robot 50, adversary 30, alternating 80; about 6 s CPU),
# checkpointed and logged every 10, so that kills land inside training rather than after it.
# KILL_RESUME_FULL=1: 300 steps (100, 50, 150) checkpointed and logged every 20.
FULL = os.environ.get("KILL_RESUME_FULL") == "1"
STEPS, EVERY = ((100, 50, 150), 20) if FULL else ((50, 30, 80), 10)
LONGER = [
    "--quick",
    *("--set", f"pretrain_robot_steps={STEPS[0]}"),
    *("--set", f"pretrain_adversary_steps={STEPS[1]}"),
    *("--set", f"alternate_steps={STEPS[2]}"),
    *("--set", f"checkpoint_every={EVERY}"),
    *("--set", f"log_every={EVERY}"),
]
LOGGED = list(range(EVERY, sum(STEPS) + 1, EVERY))


# the server imports these once; every training process is forked from it (fast, and without the
# threads of the pytest process)
FORKS = multiprocessing.get_context("forkserver")
FORKS.set_forkserver_preload(["comparisons.cli", "slide.train_policy", "torch._dynamo", __name__])


def _cli(argv: list[str], log: str) -> None:
    """The body of a training process: `slide argv` on one thread, uncompiled, its stderr (and any
    traceback) into `log`; the exit status is main's."""
    from tqdm import tqdm

    os.environ.update(OMP_NUM_THREADS="1", SLIDE_NO_COMPILE="1")
    os.chdir(REPO)
    tqdm.set_lock(threading.RLock())  # not tqdm's named semaphore, which a SIGKILL would leave behind
    with open(log, "w") as err:
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = main(argv)
        except BaseException:
            traceback.print_exc(file=err)
            code = 1
    sys.exit(code)


def _launch(argv: list[str]) -> multiprocessing.process.BaseProcess:
    log = Path(argv[argv.index("--run-dir") + 1]).parent / f"stderr-{time.monotonic_ns()}.txt"
    log.parent.mkdir(parents=True, exist_ok=True)
    proc = FORKS.Process(target=_cli, args=(argv, str(log)), daemon=True)
    proc.log = log  # type: ignore[attr-defined]
    proc.start()
    return proc


def _finish(proc: multiprocessing.process.BaseProcess, timeout: float = 300) -> None:
    """Wait for a training process; it must exit 0 (else its stderr is the failure message)."""
    proc.join(timeout)
    assert proc.exitcode == 0, (proc.exitcode, proc.log.read_text())  # type: ignore[attr-defined]


def _state(run: Path) -> tuple[int | None, list[int], list[str]]:
    """What a kill left: the checkpoint's step (None: none yet), the logged steps, temporary files."""
    ckpt = run / "checkpoint.pt"
    step = torch.load(ckpt, weights_only=True)["counters"]["grad_steps"] if ckpt.is_file() else None
    log = run / "metrics.jsonl"
    steps = (
        [json.loads(line)["grad_steps"] for line in log.read_text().splitlines() if line.endswith("}")]
        if log.is_file()
        else []
    )
    return (
        step,
        steps,
        sorted(p.name for d in (run, run.parent / "out") if d.is_dir() for p in d.iterdir() if ".tmp" in p.name),
    )


def uninterrupted(root: Path) -> tuple[Path, float]:
    """The lengthened quick Robust-RA run trained without a kill (root/run, root/out), and its
    training's wall time (s)."""
    argv = [
        "train-policy",
        "--method",
        "robust-ra",
        *LONGER,
        "--run-dir",
        str(root / "run"),
        "--out",
        str(root / "out"),
    ]
    _finish(_launch(argv))
    return root, json.loads((root / "out" / "meta.json").read_text())["wall_time_s"]


def train_with_kills(root: Path, kills: int, seed: int, window: float) -> tuple[Path, Path, list[tuple]]:
    """Start the lengthened quick Robust-RA run in root/run (export root/out), SIGKILL it `kills` times
    at random points (the first kill once a randomly chosen checkpoint short of the last is written, the
    process stopped and checked first so it lands mid-training, else between 20% and 80% of `window`,
    the uninterrupted training's seconds, after the first process's start-up; each later one up to the
    share of `window` that the steps still to go would take, plus half a second for a resumed start-up
    or the export),
    resuming it after each (or starting it again, as the resume error says, when no checkpoint was
    written yet), then resume it to the end. Returns the run and export folders and, per kill, its
    delay (s) and what it left (see _state)."""
    run, out = root / "run", root / "out"
    start = ["train-policy", "--method", "robust-ra", *LONGER, "--run-dir", str(run), "--out", str(out)]
    rng, delays, startup = random.Random(seed), [], None
    for _ in range(kills):
        argv = (
            start
            if not (run / "checkpoint.pt").is_file()
            else ["train-policy", "--method", "robust-ra", "--run-dir", str(run), "--resume"]
        )
        t0 = time.perf_counter()
        proc = _launch(argv)
        if startup is None:  # calibrate: the first process's imports and set-up end when run.json appears
            while not (run / "run.json").is_file() and proc.is_alive():
                time.sleep(0.01)
            startup = time.perf_counter() - t0
        done = _state(run)[0] or 0
        target = rng.choice(LOGGED[1:-1])  # the first kill: after a random checkpoint short of the last
        if not delays and _kill_after_a_mid_training_checkpoint(proc, run, t0, startup + 2 * window, target):
            delays.append((round(time.perf_counter() - t0, 3), _state(run)))
            continue
        delay = startup + (
            rng.uniform(0.2, 0.8) * window if not delays else rng.uniform(0.0, window * (1 - done / LOGGED[-1]) + 0.5)
        )
        time.sleep(max(0.0, delay - (time.perf_counter() - t0)))
        proc.kill()  # SIGKILL
        proc.join()
        delays.append((round(delay, 3), _state(run)))
    argv = ["train-policy", "--method", "robust-ra", "--run-dir", str(run), "--resume"]
    if not (run / "checkpoint.pt").is_file():
        argv = start
    _finish(_launch(argv))
    return run, out, delays


def _kill_after_a_mid_training_checkpoint(proc, run: Path, t0: float, by: float, target: int) -> bool:
    """SIGKILL the training once it has written its checkpoint of step `target` or later but before its
    last (stopped with SIGSTOP and checked again first, so the kill lands mid-training whatever the
    machine's speed); False, and the process left running, if none is seen within `by` seconds of t0."""
    while time.perf_counter() - t0 < by and proc.is_alive():
        step = _state(run)[0]
        if step is not None and target <= step < LOGGED[-1]:
            os.kill(proc.pid, signal.SIGSTOP)
            if (_state(run)[0] or 0) < LOGGED[-1]:
                proc.kill()  # SIGKILL
                proc.join()
                return True
            os.kill(proc.pid, signal.SIGCONT)
            return False
        time.sleep(0.005)
    return False


def assert_same_as_uninterrupted(run: Path, out: Path, ref: Path) -> None:
    """Weights, log and command as the uninterrupted run in ref/run, ref/out; no temporary files."""
    got, want = (torch.load(d / "policy.pt", weights_only=True)["nets"] for d in (out, ref / "out"))
    assert set(got) == set(want)
    assert all(torch.equal(got[n][k], v) for n in want for k, v in want[n].items())

    def log(folder):
        return [
            {k: v for k, v in json.loads(line).items() if k not in TIMING}
            for line in (folder / "metrics.jsonl").read_text().splitlines()
        ]

    assert log(run) == log(ref / "run") and [r["grad_steps"] for r in log(run)] == LOGGED
    assert log(out) == log(run)
    command = json.loads((out / "meta.json").read_text())["command"]
    reference = json.loads((ref / "out" / "meta.json").read_text())["command"]
    assert command == reference.replace(str(ref / "run"), str(run)).replace(str(ref / "out"), str(out))
    left = [p.name for d in (run, out) for p in d.iterdir() if ".tmp" in p.name]
    assert left == []


def test_a_run_killed_several_times_ends_as_the_uninterrupted_one(tmp_path):
    ref, train_s = uninterrupted(tmp_path / "reference")
    run, out, delays = train_with_kills(tmp_path / "killed", kills=KILLS, seed=0, window=train_s)
    assert len(delays) == KILLS
    print(
        f"training {train_s:.1f} s; kills (delay s, (checkpoint step, logged steps, temporary files)):",
        *delays,
        sep="\n  ",
    )
    mid_training = [d for d, (step, _, _) in delays if step is None or step < LOGGED[-1]]
    assert mid_training, "no kill landed inside training: the run is too short for the kill window"
    assert_same_as_uninterrupted(run, out, ref)
