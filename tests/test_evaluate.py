"""The closed-loop evaluator and the command line: pairing, determinism, clear errors."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from comparisons.cli import main
from comparisons.evaluate import Trials, run_closed_loop
from comparisons.reports.tables import evaluate_methods
from slide.nominal import NominalController


def test_outcomes_agree_with_an_independent_replay(scene):
    """Replay one trial step by step with the scene and human directly and compare its outcome."""
    from slide.humans import SimulatedHuman

    trials = Trials.sample(scene, 40, 3)
    out = run_closed_loop(scene, NominalController(scene), "stubborn", trials, progress=False)
    ctrl = NominalController(scene)
    human = SimulatedHuman(scene, "stubborn", trials.human_goals, torch.Generator().manual_seed(trials.seed + 1))
    x = trials.states.clone()
    first_hit = torch.full((40,), -1)
    first_reach = torch.full((40,), -1)
    for k in range(scene.config.steps):
        u = torch.from_numpy(ctrl(x.numpy()))
        x = scene.step(x, u, human.act(x))
        hit, reach = scene.failure_margin(x) > 0, scene.target_margin(x) <= 0
        first_hit = torch.where((first_hit < 0) & hit & (first_reach < 0), k + 1, first_hit)
        first_reach = torch.where((first_reach < 0) & reach & ~hit & (first_hit < 0), k + 1, first_reach)
    # trials that ended in the batch freeze; the replay keeps stepping, so compare the first event
    np.testing.assert_array_equal(out.collision, (first_hit > 0).numpy())
    np.testing.assert_array_equal(out.completion, (first_reach > 0).numpy())
    np.testing.assert_array_equal(out.end_step[out.completion], first_reach[out.completion].numpy())
    # the summary's time is over the replay's completed trials only, in seconds
    s = out.summary(scene.config.dt)
    done = (first_reach > 0).numpy()
    assert s["completion_time_mean"] == pytest.approx((first_reach.numpy()[done] * scene.config.dt).mean())
    assert s["timeout_rate"] == pytest.approx(((first_hit < 0) & (first_reach < 0)).double().mean().item())


def test_same_seed_same_initial_conditions(scene):
    a, b = Trials.sample(scene, 30, 5), Trials.sample(scene, 30, 5)
    assert torch.equal(a.states, b.states) and torch.equal(a.human_goals, b.human_goals)
    assert not torch.equal(a.states, Trials.sample(scene, 30, 6).states)


def test_cli_json_is_byte_identical_for_the_same_seed(tmp_path, capsys):
    paths = [tmp_path / "a.json", tmp_path / "b.json"]
    for p in paths:
        assert main(["evaluate", "--methods", "nosafety", "--trials", "40", "--seed", "1", "--out", str(p)]) == 0
    assert paths[0].read_bytes() == paths[1].read_bytes()
    r = json.loads(paths[0].read_text())
    assert set(r) == {"human", "trials", "seed", "methods", "scene_config", "intervals", "paired"}
    assert r["scene_config"]["robot"]["joint_friction"] == [10.0, 10.0]  # the default (fast-robot) scene
    assert {"collision_rate", "completion_rate", "timeout_rate", "completion_time_mean", "completion_time_std"} <= set(
        r["methods"]["nosafety"]
    )


def test_cli_histogram(tmp_path, capsys):
    png = tmp_path / "h.png"
    assert main(["evaluate", "--trials", "20", "--histogram", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["evaluate", "--methods", "nosafety,warp"], "unknown method 'warp'"),
        (["evaluate", "--human", "lazy"], "unknown human 'lazy'"),
    ],
)
def test_cli_bad_names_give_one_clear_line(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_cli_negative_trials(capsys):
    with pytest.raises(SystemExit) as e:
        main(["evaluate", "--trials", "-5"])
    assert e.value.code == 2 and "positive integer" in capsys.readouterr().err


def test_trials_must_be_positive(scene):
    with pytest.raises(ValueError, match="positive integer"):
        Trials.sample(scene, 0, 0)


def test_controller_bad_state_is_a_clear_error(scene):
    with pytest.raises(ValueError, match="shape"):
        NominalController(scene)(np.zeros((2, 5)))


def test_bench_report_formats_each_section_as_a_table(tmp_path):
    """The report's layout on two stand-in sections (the measurements themselves are `slide bench`'s)."""
    from comparisons.bench.run import SECTIONS, bench_simulator, run_benchmarks

    fake = [("First", lambda quick: [("a", "1 ms")]), ("Second", lambda quick: [("b", "2 µs"), ("c", "3")])]
    text = run_benchmarks(str(tmp_path / "b.md"), quick=True, sections=fake)
    assert (tmp_path / "b.md").read_text() == text
    body = text.split("\n\n", 2)[2]
    assert body == (
        "## First\n\n| what | measured |\n|---|---|\n| a | 1 ms |\n\n"
        "## Second\n\n| what | measured |\n|---|---|\n| b | 2 µs |\n| c | 3 |\n"
    )
    assert all(callable(fn) for _, fn in SECTIONS)
    rows = bench_simulator(True)  # one real section at quick size: rows of (what, measured)
    assert rows and all(isinstance(k, str) and isinstance(v, str) for k, v in rows)


def test_evaluate_methods_pairs_rows(scene):
    res, outs = evaluate_methods(["nosafety", "nosafety"], "adversarial", 20, 0, scene, progress=False)
    assert list(res["methods"]) == ["nosafety"]


def test_viscous_scene_policies_run_on_their_scene_and_are_refused_on_another(tmp_path, capsys):
    archive = Path(__file__).resolve().parents[1] / "paper_results/checkpoints/viscous"
    dirs = ["--policy-dir", f"robust-ra={archive / 'robust-ra'}", "--policy-dir", f"slide={archive / 'slide'}"]
    out = tmp_path / "r.json"
    assert (
        main(
            ["evaluate", "--scene", "viscous", "--methods", "robust-ra,slide", "--trials", "4", "--out", str(out)]
            + dirs
        )
        == 0
    )
    assert json.loads(out.read_text())["scene_config"]["robot"]["joint_friction"] == [20.0, 20.0]
    capsys.readouterr()
    assert main(["evaluate", "--methods", "robust-ra", "--trials", "4"] + dirs[:2]) == 2
    assert "trained on a different scene" in capsys.readouterr().err
    assert main(["evaluate", "--scene", "warp", "--trials", "4"]) == 2
    assert "unknown scene 'warp'" in capsys.readouterr().err
