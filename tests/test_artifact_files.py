"""Artefact files: strict JSON (no NaN/Infinity written, the file and key named), the same bytes for the
same object saved twice (torch files), and training that fails closed (a non-finite loss or parameter
stops the run naming the step and the term, with no export and the last good checkpoint kept)."""

import hashlib
import json
import zipfile
from pathlib import Path

import pytest
import torch

from comparisons.cli import main
from slide.io import ArtifactError, atomic_torch_save, atomic_write_json, read_json, to_json, undefined_as_null
from slide.reach_avoid.jsonl import append_jsonl, read_jsonl
from slide.reach_avoid.solver import ReachAvoidSolver
from slide.train_policy import remove_stale_temporaries
from slide.training_checks import TrainingDiverged

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "paper_results/checkpoints"


def _exit_code(argv) -> int:
    """The command's exit status, whether its parser (SystemExit) or its body (ValueError) refused."""
    try:
        return main(argv)
    except SystemExit as e:
        return e.code


def _sha(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test_json_writes_refuse_non_finite_numbers_naming_the_file_and_key(tmp_path):
    path = tmp_path / "meta.json"
    with pytest.raises(ValueError, match=r"meta\.json: refusing to write non-finite numbers .* at a\.b\[1\], c"):
        atomic_write_json(path, {"a": {"b": [1.0, float("nan")]}, "c": float("-inf"), "d": 2})
    assert not path.exists() and list(tmp_path.iterdir()) == []
    log = tmp_path / "metrics.jsonl"
    append_jsonl(log, {"grad_steps": 1, "critic_loss": 0.5})
    with pytest.raises(ValueError, match=r"metrics\.jsonl: .* at critic_loss"):
        append_jsonl(log, {"grad_steps": 2, "critic_loss": float("inf")})
    assert read_jsonl(log) == [{"grad_steps": 1, "critic_loss": 0.5}]  # nothing half-appended
    atomic_write_json(path, {"x": 1.5, "y": None})
    assert json.loads(path.read_text(), parse_constant=pytest.fail) == {"x": 1.5, "y": None}
    assert to_json(undefined_as_null({"mean": float("nan"), "n": [0, float("inf")]}), path) == (
        '{"mean": null, "n": [0, null]}'
    )
    path.write_text('{"x": NaN}')
    with pytest.raises(ArtifactError, match=r"meta\.json is not valid JSON .*NaN"):
        read_json(path)


def test_no_json_dumps_writes_without_the_strict_helper():
    """Every JSON write in the product goes through slide.io.to_json (allow_nan=False)."""
    offenders = []
    for package in ("safefilters", "slide", "comparisons"):
        for f in sorted((REPO / package).rglob("*.py")):
            for n, line in enumerate(f.read_text().splitlines(), 1):
                if (
                    ("json.dump(" in line or "json.dumps(" in line)
                    and f.name != "io.py"
                    and "json.loads(json.dumps" not in line
                ):
                    offenders.append(f"{f.relative_to(REPO)}:{n}")
    assert offenders == []


def test_a_torch_file_has_the_same_bytes_whatever_its_name_and_temporary(tmp_path):
    obj = {"w": torch.arange(6.0).reshape(2, 3), "meta": {"kind": "x"}}
    atomic_torch_save(obj, tmp_path / "a.pt")
    atomic_torch_save(obj, tmp_path / "sub" / "b.pt")
    assert _sha(tmp_path / "a.pt") == _sha(tmp_path / "sub" / "b.pt")
    assert {n.split("/")[0] for n in zipfile.ZipFile(tmp_path / "a.pt").namelist()} == {"archive"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pt", "sub"]  # no staging folder left
    stale = tmp_path / ".checkpoint.abc123.tmp.pt"  # what a kill during a save leaves
    stale.mkdir()
    (stale / "archive.pt").write_bytes(b"half")
    assert remove_stale_temporaries(tmp_path) == [stale] and not stale.exists()


def test_a_policy_and_a_predictor_saved_twice_give_the_same_bytes(tmp_path):
    from slide.predictor_io import load_predictor, save_predictor
    from slide.train_predictor import TrainConfig

    solver = ReachAvoidSolver.load(SHIPPED / "robust-ra/policy.pt")
    solver.save(tmp_path / "p1.pt", training_state=False)
    solver.save(tmp_path / "p2.pt", training_state=False)
    assert _sha(tmp_path / "p1.pt") == _sha(tmp_path / "p2.pt")
    model = load_predictor(SHIPPED / "predictors/marginal.pt", kind="marginal")
    meta = model.meta
    for name in ("m1.pt", "m2.pt"):
        save_predictor(
            model,
            tmp_path / name,
            scene_config=meta["scene_config"],
            data_config=meta["data_config"],
            train_config=TrainConfig(),
            metrics={"wall_time_s": 1.0},
            command="c",
        )
    assert _sha(tmp_path / "m1.pt") == _sha(tmp_path / "m2.pt")


def test_slide_data_twice_gives_byte_identical_files(tmp_path, monkeypatch):
    hashes = []
    for run in ("one", "two"):
        (tmp_path / run).mkdir()
        monkeypatch.chdir(tmp_path / run)  # the same command line (its --out is recorded in the file)
        assert main(["data", "--trajectories", "2", "--seed", "0", "--out", "d.pt"]) == 0
        hashes.append(_sha(tmp_path / run / "d.pt"))
    assert hashes[0] == hashes[1]


def test_a_diverging_policy_training_stops_naming_the_step_and_term_and_exports_nothing(tmp_path, capsys):
    run, out = tmp_path / "run", tmp_path / "out"
    argv = ["train-policy", "--method", "robust-ra", "--quick", "--run-dir", str(run), "--out", str(out)]
    assert _exit_code(argv + ["--set", "lr_critic=inf"]) == 2  # refused by the config, or at the first step
    err = capsys.readouterr().err
    assert "lr_critic" in err or "training diverged at gradient step 0" in err, err
    assert not out.exists() and not (run / "checkpoint.pt").exists()
    assert main(argv + ["--set", "lr_critic=1e30"]) == 2  # finite, but the first critic step overflows
    err = capsys.readouterr().err.strip()
    assert "training diverged at gradient step" in err and "loss is nan" in err and "\n" not in err, err
    assert not out.exists() and not (run / "checkpoint.pt").exists()


def test_a_checkpoint_with_non_finite_weights_is_never_written_over_a_good_one(tmp_path):
    from slide.games import ArmGame
    from slide.presets import preset

    solver = ReachAvoidSolver(ArmGame(), preset("quick"))
    path = tmp_path / "checkpoint.pt"
    solver.save(path)
    good = path.read_bytes()
    with torch.no_grad():
        solver.log_alpha["robot"].fill_(float("inf"))
    with pytest.raises(
        TrainingDiverged, match=r"gradient step 0 .*checkpoint\.pt.*1 non-finite values in temperatures"
    ):
        solver.save(path)
    assert path.read_bytes() == good and sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]


def test_a_diverging_predictor_training_stops_and_saves_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["data", "--trajectories", "3", "--seed", "0", "--out", "d.pt"]) == 0
    argv = ["train-predictor", "--kind", "marginal", "--data", "d.pt", "--out", "p.pt", "--epochs", "2"]
    capsys.readouterr()
    assert _exit_code(argv + ["--lr", "inf"]) == 2  # refused by the option's check, or at the first batch
    err = capsys.readouterr().err
    assert "--lr" in err or "training diverged at epoch 1" in err, err
    assert main(argv + ["--lr", "1e30"]) == 2
    err = capsys.readouterr().err
    assert "training diverged at epoch 1" in err and "loss" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.pt"]
