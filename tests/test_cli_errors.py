"""Bad command-line input fails before any work: one line naming the input, a non-zero exit, and no
file written or changed (issue 29's rows, one test each)."""

import os
import shutil
from pathlib import Path

import pytest

from comparisons.cli import main

ROOT = Path(__file__).resolve().parents[1]


def tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def fails_cleanly(argv: list[str], capsys, match: str, folder: Path) -> str:
    """Run `slide argv`: exit 2 (argparse or the command), one error line matching `match`, `folder`
    unchanged."""
    before = tree(folder)
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own errors
        code = e.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, (argv, err)
    assert err and match in err[-1], err
    assert "Traceback" not in "\n".join(err)
    assert tree(folder) == before, "a failing command wrote or changed files"
    return err[-1]


def test_out_naming_a_folder_fails_before_the_evaluation(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results").mkdir()
    fails_cleanly(
        ["evaluate", "--methods", "nosafety", "--trials", "500", "--out", "results"],
        capsys,
        "--out results is a folder",
        tmp_path,
    )


def test_out_under_a_file_fails_before_the_evaluation(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file.txt").write_text("x")
    fails_cleanly(
        ["evaluate", "--methods", "nosafety", "--trials", "500", "--out", "file.txt/r.json"],
        capsys,
        "file.txt is a file, not a folder",
        tmp_path,
    )


def test_bad_histogram_fails_before_the_json_is_written(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file.txt").write_text("x")
    fails_cleanly(
        ["evaluate", "--methods", "nosafety", "--trials", "500", "--out", "r.json", "--histogram", "file.txt/h.png"],
        capsys,
        "--histogram",
        tmp_path,
    )
    fails_cleanly(
        ["evaluate", "--methods", "nosafety", "--trials", "500", "--out", "r.json", "--histogram", "h.txt"],
        capsys,
        ".png, .pdf or .svg",
        tmp_path,
    )


def test_policy_dir_for_a_method_not_requested_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    fails_cleanly(
        [
            "evaluate",
            "--methods",
            "nosafety",
            "--trials",
            "5",
            "--policy-dir",
            "robust-ra=paper_results/checkpoints/robust-ra",
        ],
        capsys,
        "--policy-dir names robust-ra, which --methods does not request",
        tmp_path,
    )


@pytest.mark.parametrize("seed", ["-1", str(2**63), "1e3"])
def test_out_of_range_seed_names_the_range(seed, tmp_path, capsys):
    fails_cleanly(["evaluate", "--methods", "nosafety", "--trials", "5", "--seed", seed], capsys, "--seed", tmp_path)


def test_a_broken_later_checkpoint_fails_before_earlier_methods_run(tmp_path, capsys, monkeypatch):
    """Every controller is built (every checkpoint loaded) before the first method runs: a truncated
    policy named last fails at once, not after NoSafety's 1000 trials."""
    monkeypatch.chdir(ROOT)
    bad = tmp_path / "robust-ra"
    shutil.copytree(ROOT / "paper_results/checkpoints/robust-ra", bad)
    (bad / "policy.pt").write_bytes(b"")
    calls = []
    import comparisons.tables as tables

    monkeypatch.setattr(tables, "run_closed_loop", lambda *a, **k: calls.append(1))
    fails_cleanly(
        ["evaluate", "--methods", "nosafety,robust-ra", "--trials", "1000", "--policy-dir", f"robust-ra={bad}"],
        capsys,
        "policy.pt",
        tmp_path,
    )
    assert not calls


def test_missing_checkpoint_outside_the_repository_says_where_it_looked(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("SLIDE_CHECKPOINTS", raising=False)
    line = fails_cleanly(["evaluate", "--methods", "robust-ra", "--trials", "5"], capsys, "robust-ra", tmp_path)
    assert str(tmp_path.resolve()) in line or "SLIDE_CHECKPOINTS" in line


def test_train_predictor_never_writes_into_the_shipped_checkpoints_unasked(tmp_path, capsys, monkeypatch):
    shipped = tmp_path / "shipped"
    shutil.copytree(ROOT / "paper_results/checkpoints/predictors", shipped / "predictors")
    monkeypatch.setenv("SLIDE_CHECKPOINTS", str(shipped))
    monkeypatch.chdir(tmp_path)
    fails_cleanly(
        ["train-predictor", "--kind", "cbp", "--data", "missing.pt", "--out", str(shipped / "predictors" / "cbp.pt")],
        capsys,
        "--overwrite-shipped",
        tmp_path,
    )


@pytest.mark.parametrize(
    "argv, match",
    [
        (["reproduce", "--out", "file.txt", "--trials", "2"], "file.txt is a file"),
        (["bench", "--out", "."], "is a folder"),
        (["data", "--trajectories", "2", "--out", "file.txt/d.pt"], "file.txt is a file"),
    ],
)
def test_other_commands_check_their_outputs_first(argv, match, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file.txt").write_text("x")
    fails_cleanly(argv, capsys, match, tmp_path)
    assert os.listdir(tmp_path) == ["file.txt"]
