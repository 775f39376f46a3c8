"""`slide train-policy`: presets, --config/--set, the regenerated command, the shipped folder's
protection, resume provenance and the log after a resume."""

import json
import shlex
import shutil
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from comparisons.cli import main
from slide import paths, presets
from slide.policy_io import load_policy
from slide.reach_avoid.solver import ReachAvoidSolver
from slide.train_policy import TrainRun

REPO = Path(__file__).resolve().parents[1]


def _solver_of_command(command: str):
    """The SolverConfig a recorded command trains, resolved by the CLI's own parser and the presets."""
    import argparse

    from comparisons.cli.policies import add_args

    p = argparse.ArgumentParser()
    add_args(p)
    a = p.parse_args(shlex.split(command)[2:])
    settings = presets.parse_settings(a.settings)
    return presets.solver_config(a.preset, a.config, settings)


def test_presets_reproduce_the_shipped_configs_and_name_the_choices():
    # every field the shipped exports saved is the paper preset's (later fields take their defaults there)
    root = REPO / paths.DEFAULT_ROOT  # the repository's shipped files, whatever $SLIDE_CHECKPOINTS says
    paper = presets.preset("paper").flat()  # the shipped exports saved their configs flat (version 1)
    metas = sorted(root.glob("**/meta.json"))
    assert len([m for m in metas if (m.parent / "policy.pt").is_file()]) == 9
    for meta in metas:
        if (meta.parent / "policy.pt").is_file():
            saved = json.loads(meta.read_text())["config"]["solver"]
            assert {k: paper[k] for k in saved} == saved, meta
    assert presets.preset("robust-ra") == presets.preset("paper") != presets.preset("quick")
    with pytest.raises(ValueError, match="unknown solver preset 'fast'; choose from paper, quick, robust-ra"):
        presets.preset("fast")


def test_config_file_and_set_reach_every_field_and_the_command_retrains_the_same_config(tmp_path, capsys):
    toml = tmp_path / "solver.toml"
    toml.write_text("gamma_end = 0.95\nmean_action_share = 0.25\nterminal_margin = 0.1\n")
    run, out = tmp_path / "run", tmp_path / "out"
    assert (
        main(
            [
                "train-policy",
                "--method",
                "robust-ra",
                "--quick",
                "--seed",
                "3",
                "--config",
                str(toml),
                "--set",
                "terminal_margin=0.2",
                "--set",
                "deterministic_robot_target=true",
                "--failure-buffer",
                "0.02",
                "--run-dir",
                str(run),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    meta = json.loads((out / "meta.json").read_text())
    solver = meta["config"]["solver"]
    want = replace(
        presets.QUICK,
        seed=3,
        gamma_end=0.95,
        mean_action_share=0.25,
        terminal_margin=0.2,
        deterministic_robot_target=True,
    )
    assert solver == want.to_dict()  # --set after --config after the preset
    assert meta["command"] == (
        "slide train-policy --method robust-ra --preset quick --set seed=3 --set mean_action_share=0.25 "
        "--set gamma_end=0.95 --set terminal_margin=0.2 --set deterministic_robot_target=true "
        f"--run-dir {run} --out {out} --failure-buffer 0.02 --threads 1"
    )
    assert _solver_of_command(meta["command"]) == want
    assert meta["config"]["game"]["failure_buffer"] == 0.02
    assert load_policy("robust-ra", out)[1].failure_buffer == 0.02
    capsys.readouterr()
    for flags, msg in (
        (["--seed", "4", "--resume"], "keeps its own config"),
        (["--set", "gamma_end=0.9", "--resume"], "keeps its own config"),
        (["--set", "average_robot=2", "--resume", "--export-only"], "keeps its own config"),
        (["--average-robot", "2", "--resume"], "--resume --export-only"),
        (["--set", "warp=1"], "unknown SolverConfig field 'warp'; valid fields: seed, device"),
        (["--set", "seed"], "--set takes key=value"),
        (["--quick", "--preset", "paper"], "conflicts with --preset paper"),
        (["--set", "gamma_end=1.0"], "gamma"),
    ):
        assert (
            main(
                [
                    "train-policy",
                    "--method",
                    "robust-ra",
                    "--run-dir",
                    str(run if "--resume" in flags else tmp_path / "r2"),
                    "--out",
                    str(tmp_path / "o2"),
                    *flags,
                ]
            )
            == 2
        )
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1, (flags, err)
    assert not (tmp_path / "o2").exists() and not (tmp_path / "r2").exists()


def test_the_shipped_checkpoints_are_written_only_when_asked(tmp_path, monkeypatch, capsys):
    shipped = tmp_path / "shipped"
    (shipped / "robust-ra").mkdir(parents=True)
    (shipped / "robust-ra" / "policy.pt").write_bytes(b"shipped weights")
    (shipped / "robust-ra" / "meta.json").write_text("{}")
    before = {p: p.read_bytes() for p in shipped.rglob("*") if p.is_file()}
    monkeypatch.setenv("SLIDE_CHECKPOINTS", str(shipped))
    monkeypatch.chdir(tmp_path)
    assert main(["train-policy", "--method", "robust-ra", "--quick"]) == 0  # default run dir and export
    assert (tmp_path / "runs/robust-ra/export/policy.pt").is_file()
    capsys.readouterr()
    assert (
        main(
            ["train-policy", "--method", "robust-ra", "--quick", "--run-dir", "r2", "--out", str(shipped / "robust-ra")]
        )
        == 2
    )
    assert "--overwrite-shipped" in capsys.readouterr().err and not Path("r2").exists()
    assert {p: p.read_bytes() for p in shipped.rglob("*") if p.is_file()} == before
    assert (
        main(
            [
                "train-policy",
                "--method",
                "robust-ra",
                "--resume",
                "--export-only",
                "--out",
                str(shipped / "robust-ra"),
                "--overwrite-shipped",
            ]
        )
        == 0
    )
    meta = json.loads((shipped / "robust-ra/meta.json").read_text())
    assert meta["command"].endswith("--out runs/robust-ra/export --threads 1")  # the run's original command
    load_policy("robust-ra")  # the shipped location now holds this run's export


def test_a_resume_keeps_the_original_command_and_logs_each_step_once(tmp_path, monkeypatch, capsys):
    run, out = tmp_path / "run", tmp_path / "out"
    start = [
        "train-policy",
        "--method",
        "robust-ra",
        "--quick",
        "--set",
        "gamma_end=0.95",
        "--run-dir",
        str(run),
        "--out",
        str(out),
    ]
    train = ReachAvoidSolver.train

    def killed_at(step):
        """train, killed right after logging `step` (None: before it starts): what was written stays."""

        def stop(rec):
            if rec["grad_steps"] == step:
                raise KeyboardInterrupt

        def train_until(self, **kw):
            if step is not None:
                train(self, callback=stop, **kw)
            raise KeyboardInterrupt

        return train_until

    monkeypatch.setattr(ReachAvoidSolver, "train", killed_at(None))  # before its first checkpoint
    with pytest.raises(KeyboardInterrupt):
        main(start)
    monkeypatch.setattr(ReachAvoidSolver, "train", train)
    capsys.readouterr()
    assert main(["train-policy", "--method", "robust-ra", "--run-dir", str(run), "--resume"]) == 2
    err = capsys.readouterr().err
    command = err.split("start it again with `")[1].split("`")[0]
    assert command == (
        f"slide train-policy --method robust-ra --preset quick --set gamma_end=0.95 "
        f"--run-dir {run} --out {out} --threads 1"
    )  # conftest's OMP_NUM_THREADS
    monkeypatch.setattr(ReachAvoidSolver, "train", killed_at(60))  # the suggested command, killed after step 60
    with pytest.raises(KeyboardInterrupt):
        main(shlex.split(command)[1:])
    steps = [json.loads(line)["grad_steps"] for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert (
        steps == [20, 40, 60] and torch.load(run / "checkpoint.pt", weights_only=True)["counters"]["grad_steps"] == 40
    )
    monkeypatch.setattr(ReachAvoidSolver, "train", train)
    assert main(["train-policy", "--method", "robust-ra", "--run-dir", str(run), "--resume"]) == 0
    steps = [json.loads(line)["grad_steps"] for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert steps == [20, 40, 60, 80, 100]
    assert json.loads((out / "meta.json").read_text())["command"] == command  # exported where it was started to


def test_a_named_scene_with_its_predictors_and_a_weight_average_re_exported(tmp_path, capsys):
    # a viscous-scene SLIDE policy with its own predictors, the adopted options on and the last-2 average:
    # the meta records all of it; the export deploys the average; a re-export deploys another robot
    from slide.config import viscous_drive_scene

    predictors = tmp_path / "viscous-predictors"
    shutil.copytree(REPO / paths.DEFAULT_ROOT / "viscous/predictors", predictors)
    run, out = tmp_path / "run", tmp_path / "set" / "slide"
    sets = [
        "failure_penalty=0.3",
        "propagate_failure=true",
        "mean_rows_n_step=3",
        "margin_shaping=0.05",
        "mean_action_share=0.25",
        "average_robot=2",
    ]
    assert (
        main(
            [
                "train-policy",
                "--method",
                "slide",
                "--quick",
                "--scene",
                "viscous",
                "--predictors",
                str(predictors),
                *[w for s in sets for w in ("--set", s)],
                "--run-dir",
                str(run),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    meta = json.loads((out / "meta.json").read_text())
    assert _solver_of_command(meta["command"]) == replace(
        presets.QUICK,
        failure_penalty=0.3,
        propagate_failure=True,
        mean_rows_n_step=3,
        margin_shaping=0.05,
        mean_action_share=0.25,
        average_robot=2,
    )
    assert meta["command"].endswith(f"--predictors {predictors} --scene viscous --threads 1")
    assert meta["config"]["game"]["scene"]["robot"]["joint_friction"] == [20.0, 20.0]
    assert meta["robot_average"] == {"k": 2, "averaged_borns": [80, 100]} and meta["predictor_dir"] == str(predictors)
    ckpt = torch.load(run / "checkpoint.pt", weights_only=True)
    snap80 = {m["born"]: m["actor"] for m in ckpt["robot_snapshots"]}[80]
    final = ckpt["nets"]["robot"]
    got = torch.load(out / "policy.pt", weights_only=True)["nets"]["robot"]
    assert all(torch.allclose(got[k], (snap80[k] + final[k]) / 2, rtol=0, atol=1e-7) for k in final)
    # a re-export of the same run with --average-robot 0 deploys its final robot, and says so in its command
    assert (
        main(
            [
                "train-policy",
                "--method",
                "slide",
                "--scene",
                "viscous",
                "--predictors",
                str(predictors),
                "--run-dir",
                str(run),
                "--out",
                str(tmp_path / "final"),
                "--resume",
                "--export-only",
                "--average-robot",
                "0",
            ]
        )
        == 0
    )
    final_meta = json.loads((tmp_path / "final" / "meta.json").read_text())
    assert "robot_average" not in final_meta and "average_robot" not in final_meta["command"]
    again = torch.load(tmp_path / "final" / "policy.pt", weights_only=True)["nets"]["robot"]
    assert all(torch.equal(again[k], final[k]) for k in final)
    solver, game = load_policy("slide", out, viscous_drive_scene())
    assert solver.cfg.failure_penalty == 0.3 and game.scene.config == viscous_drive_scene()
    with pytest.raises(ValueError, match="different scene"):
        load_policy("slide", out)
    capsys.readouterr()
    # resuming it on another scene is refused, naming the one it was started on
    assert (
        main(
            [
                "train-policy",
                "--method",
                "slide",
                "--run-dir",
                str(run),
                "--resume",
                "--export-only",
                "--predictors",
                str(predictors),
            ]
        )
        == 2
    )
    assert "started with scene='viscous'" in capsys.readouterr().err
    # the default scene's predictors are refused on the viscous scene, naming the scene
    assert (
        main(
            [
                "train-policy",
                "--method",
                "slide",
                "--quick",
                "--scene",
                "viscous",
                "--run-dir",
                str(tmp_path / "run2"),
                "--out",
                str(tmp_path / "o2"),
            ]
        )
        == 2
    )
    assert "different scene" in (err := capsys.readouterr().err) and "--predictors DIR" in err


@pytest.mark.parametrize(
    "fields, match",
    [
        ({"export_only": True}, "--export-only needs --resume"),
        ({"extend": 5}, "--extend continues an existing run"),
        ({"extend": -1}, "--extend must be an integer >= 0"),
        ({"resume": True, "config": presets.QUICK}, "keeps its own config"),
        ({"resume": True, "export_only": True, "export_changes": {"seed": 1}}, r"only average_robot .*\['seed'\]"),
        ({"resume": True, "export_changes": {"average_robot": 2}}, "pass --resume --export-only"),
        ({"quick": True, "preset": "paper"}, "conflicts with --preset paper"),
        ({"threads": 0}, "--threads must be a positive integer"),
        ({"failure_buffer": float("nan")}, "--failure-buffer must be a finite number"),
    ],
)
def test_a_bad_training_request_is_refused_by_name_before_any_work(fields, match, tmp_path):
    with pytest.raises(ValueError, match=match):
        TrainRun("robust-ra", tmp_path / "run", **fields)
    with pytest.raises(ValueError, match="unknown policy method 'warp'"):
        TrainRun("warp", tmp_path / "run")
    assert not (tmp_path / "run").exists()
