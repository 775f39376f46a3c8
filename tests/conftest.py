"""Shared test set-up: one thread (CI has 2 cores, and pytest runs two workers), deterministic torch,
and the known-slow tests collected first (so that `pytest -n 2 --dist loadgroup` starts them first)."""

import os
import random
import zlib

import numpy as np
import pytest

# idle OpenMP threads sleep instead of spinning: a two-thread training beside the other worker ran 7x
# slower spinning (14 s against 2 s for a quick run). Only how waiting threads wait changes, never
# how the work is split, so the floats are the same. libgomp reads it once, when torch loads it.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402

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


@pytest.fixture(autouse=True)
def seeded_global_rngs(request):
    """Each test starts torch's, numpy's and Python's global generators from a seed of its own id, so a
    test that draws from them sees the same numbers whatever ran before it on its worker."""
    seed = zlib.crc32(request.node.nodeid.encode())
    torch.manual_seed(seed)
    np.random.seed(seed)  # noqa: NPY002 (the legacy global generator is the one a stray draw uses)
    random.seed(seed)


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


# Tests that take several seconds or more (CPU seconds, one process, measured), longest first. Collected
# first in this order, the two workers of `-n 2 --dist loadgroup` start with them and share the short
# rest as they free up; a test started last would hold one worker while the other idles. A test not
# listed keeps its place after these; one renamed only loses its priority.
SLOW_FIRST = (
    "tests/test_sweep.py::test_quick_sweep_trains",  # with the next one: xdist_group ray-sweep, ~60-70 s on one worker
    "tests/test_sweep.py::test_a_killed_sweep",
    "tests/test_reach_avoid.py::test_learned_value_matches_grid_reach_avoid_set",
    "tests/test_reproduce.py::",
    "experiments/tests/test_checks.py::test_robot_snapshots_check_rows_match_the_export",
    "tests/test_kill_resume.py::",
    "tests/test_threads.py::test_a_two_thread_run",
    "tests/test_ssa.py::test_binding_states_match_cvxpy_twin",
    "tests/test_predictors.py::test_cli_end_to_end",
    "tests/test_training_cli.py::test_a_named_scene_with_its_predictors_and_a_weight_average_re_exported",
    "tests/test_qp_exact.py::test_relaxation_is_least_violation_then_nearest",
    "tests/test_packaging.py::test_unpacked_wheel_finds_its_checkpoints_from_an_empty_folder",
    "tests/test_geometry.py::test_exact_at_every_scale_and_angle",
    "tests/test_parallel.py::test_runs_in_two_processes_equal_the_runs_in_this_one",
)


def _slow_rank(nodeid: str) -> int:
    return next((i for i, prefix in enumerate(SLOW_FIRST) if nodeid.startswith(prefix)), len(SLOW_FIRST))


def pytest_collection_modifyitems(config, items):
    """The SLOW_FIRST tests first, in its order; every other test keeps its collected order (stable sort)."""
    items.sort(key=lambda item: _slow_rank(item.nodeid))
