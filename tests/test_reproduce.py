"""`slide reproduce` end to end at a tiny size: every artefact appears, and a second run is identical."""
import json

import pytest

from comparisons.reproduce import reproduce

TABLES = ["table1_closed_loop.md", "table1_closed_loop.json", "ood_all_methods.md"]


@pytest.mark.slow
def test_reproduce_twice_gives_identical_tables(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    meta = reproduce(str(a), trials=12, seed=3, progress=False)
    reproduce(str(b), trials=12, seed=3, progress=False)
    produced = sorted(p.name for p in a.iterdir())
    assert set(TABLES) <= set(produced) and "fig3_completion_times.png" in produced
    for name in produced:
        if name.endswith((".md", ".json")) and name != "reproduce_meta.json":
            assert (a / name).read_text() == (b / name).read_text(), name
    table = json.loads((a / "table1_closed_loop.json").read_text())
    assert "nosafety" in table["methods"] and table["trials"] == 12
    # every method the table leaves out is named with the command that trains it
    for what, why in meta["skipped"].items():
        assert "slide train-" in why
