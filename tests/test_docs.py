"""The documentation site builds with `mkdocs build --strict` (a warning, e.g. a broken link or a nav
entry without its page, fails it), the command-line page has a section for every `slide` command,
and the quick start's Python examples run as written."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("mkdocs") is None or importlib.util.find_spec("mkdocstrings") is None,
    reason="the docs extra is not installed (pip install -e '.[docs]'; make test installs it)",
)
def test_site_builds_strictly(tmp_path):
    cmd = [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")]
    run = subprocess.run(
        cmd, cwd=ROOT, capture_output=True, text=True, timeout=120, env=os.environ | {"NO_MKDOCS_2_WARNING": "1"}
    )
    assert run.returncode == 0, run.stderr[-4000:]
    for page in ("index.html", "quickstart/index.html", "api/safefilters/index.html", "research-log/index.html"):
        assert (tmp_path / "site" / page).is_file(), page
    api = (tmp_path / "site" / "api/safefilters/index.html").read_text()
    assert "FilterReport" in api and "merge_reports" in api  # generated from the docstrings


def test_cli_page_has_a_section_for_every_command():
    from comparisons.cli.main import COMMANDS

    page = (DOCS / "cli.md").read_text()
    headings = set(re.findall(r"^## slide (\S+)$", page, re.M))
    assert headings == {name for name, *_ in COMMANDS}


def test_quick_start_examples_run(monkeypatch, capsys):
    """Each Python block of the quick start runs as written, from the repository root, in its own
    namespace as a script's `__main__` (in this process: a fresh interpreter's torch import would be
    most of the time)."""
    blocks = re.findall(r"```python\n(.*?)```", (DOCS / "quickstart.md").read_text(), re.S)
    assert len(blocks) == 2
    monkeypatch.chdir(ROOT)
    capsys.readouterr()
    for i, code in enumerate(blocks):
        exec(compile(code, f"docs/quickstart.md, block {i + 1}", "exec"), {"__name__": "__main__"})
    assert "(4, 2)" in capsys.readouterr().out  # the SLIDE example's action batch
