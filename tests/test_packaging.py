"""The wheel works outside the repository: it is built from a copy of the sources, holds every module
of every package, the default scene's checkpoints (and not the archived scenes') and the typing
markers, and, unpacked and put first on PYTHONPATH, `slide.paths` finds its checkpoints as package
data from an empty folder and a policy loads from them (its checksum verified).

A real clean install (a new virtualenv, torch from the index, then the wheel) is too slow for the
suite (torch alone is over 200 MB); by hand:
    python -m build && python -m venv /tmp/v && /tmp/v/bin/pip install torch==2.13.0 dist/*.whl
    cd /tmp && /tmp/v/bin/python -c 'from slide.policy_io import load_policy; load_policy("slide")'
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.xdist_group("wheel")  # the module's wheel built once, on one worker

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("safefilters", "slide", "comparisons")
SHIPPED = ("robust-ra", "marginal-ra", "slide", "predictors")  # the default scene's folders
ARCHIVED = ("capable-human-14", "speed-limited", "viscous")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel built (no build isolation: the installed setuptools) from a copy of the sources, so
    that the build writes nothing into the checkout."""
    src = tmp_path_factory.mktemp("src")
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, src / pkg, ignore=ignore)
    shutil.copytree(ROOT / "paper_results/checkpoints", src / "paper_results/checkpoints", ignore=ignore)
    dist = tmp_path_factory.mktemp("dist")
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist), str(src)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    (path,) = dist.glob("slide_safefilters-*.whl")
    return path


def source_files(folder: Path, suffix: str) -> set[str]:
    return {p.relative_to(ROOT).as_posix() for p in folder.rglob(f"*{suffix}") if "__pycache__" not in p.parts}


@pytest.mark.slow
def test_wheel_holds_every_module_the_default_checkpoints_and_the_typing_markers(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for pkg in PACKAGES:  # every module of every package, subpackages included (none forgotten)
        missing = source_files(ROOT / pkg, ".py") - names
        assert not missing, f"the wheel lacks {sorted(missing)}"
        if (ROOT / pkg / "py.typed").is_file():  # each package that declares its type hints ships the marker
            assert f"{pkg}/py.typed" in names
    assert "safefilters/py.typed" in names  # the toolkit's (PEP 561)
    shipped = ROOT / "paper_results/checkpoints"
    for folder in SHIPPED:
        files = {f"slide_checkpoints/{folder}/{p.name}" for p in (shipped / folder).iterdir() if p.is_file()}
        assert files and files <= names, files - names
    assert {"slide_checkpoints/slide/policy.pt", "slide_checkpoints/predictors/cbp.pt"} <= names
    assert not [n for n in names if n.split("/")[0] == "slide_checkpoints" and n.split("/")[1] in ARCHIVED]
    assert not [n for n in names if n.startswith(("tests/", "experiments/", "paper_results/"))]


@pytest.mark.slow
def test_unpacked_wheel_finds_its_checkpoints_from_an_empty_folder(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "SLIDE_CHECKPOINTS"}
    env["PYTHONPATH"] = str(site)
    script = (
        "import slide.paths as p, slide.policy_io as io\n"
        "print(p.__file__); print(p.checkpoints_root().resolve())\n"
        "solver, game = io.load_policy('robust-ra'); print(type(solver).__name__)\n"
    )
    run = subprocess.run([sys.executable, "-c", script], cwd=elsewhere, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    module, root, solver = run.stdout.split()
    assert Path(module).is_relative_to(site)  # the wheel's code, not the checkout's
    assert Path(root) == (site / "slide_checkpoints").resolve()
    assert solver == "ReachAvoidSolver"
