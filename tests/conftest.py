"""Shared test set-up: one thread (CI has 2 cores, and pytest runs two workers), deterministic torch."""

import os

import pytest
import torch

torch.set_num_threads(1)
# trainings started by tests (in-process or as CLI subprocesses) take their thread count from here
os.environ["OMP_NUM_THREADS"] = "1"


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Every test module runs single-threaded (as the timings and the bitwise resume checks assume),
    whatever a test before it set; the count is restored afterwards."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def scene():
    from slide.scene import Scene

    return Scene()


@pytest.fixture(scope="session")
def quick_robust_run(tmp_path_factory):
    """ONE quick Robust-RA training for the export, loading and CLI tests, through the CLI as a user
    would run it: `root/run` is its run folder, `root/out` its export. Tests must not change them
    (copy them first)."""
    from comparisons.cli import main

    root = tmp_path_factory.mktemp("quick-robust-ra")
    assert (
        main(
            [
                "train-policy",
                "--method",
                "robust-ra",
                "--quick",
                "--run-dir",
                str(root / "run"),
                "--out",
                str(root / "out"),
            ]
        )
        == 0
    )
    return root
