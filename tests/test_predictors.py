"""Interaction data, the marginal and conditional predictors, the inferred control bound (issue 4)."""

import json
from pathlib import Path

import pytest
import torch

from slide.bounds import control_bound, control_bound_from_torques
from slide.data import DataConfig, generate_interactions, interactive_mask, load_dataset, save_dataset
from slide.predictor_io import load_predictor, save_predictor
from slide.predictors import (
    BehaviorPredictor,
    PredictorConfig,
    belief_features,
    dataset_examples,
    gmm_nll,
    make_features,
)
from slide.train_predictor import TrainConfig, train_predictor

pytestmark = pytest.mark.xdist_group("predictors")  # the module's tiny dataset generated once, on one worker

SHIPPED_CBP = Path(__file__).resolve().parents[1] / "paper_results/checkpoints/predictors/cbp.pt"


@pytest.fixture(scope="module")
def tiny_data(scene):
    return generate_interactions(scene, DataConfig(trajectories=6, seed=3))


def test_data_shapes_and_determinism(scene, tiny_data):
    d = tiny_data
    c = DataConfig()
    t = scene.config.steps + c.plan_steps - c.pred_steps  # 15 s + a 1 s tail for the 2 s plans
    assert d["state"].shape == (6, t + 1, 8)
    for k in ("robot_ee", "human_ee"):
        assert d[k].shape == (6, t + 1, 2)
    for k in ("robot_torque", "human_torque"):
        assert d[k].shape == (6, t, 2)
    assert d["human_goal"].shape == d["robot_goal"].shape == d["interactive"].shape == (6, t)
    assert d["human_torque"].abs().max() <= 10.0
    r_ee, h_ee = scene.end_effectors(d["state"][:, 7])
    assert torch.allclose(d["human_ee"][:, 7], h_ee.float())
    assert torch.equal(d["interactive"], interactive_mask(d["human_goal"]))
    again = generate_interactions(scene, DataConfig(trajectories=6, seed=3))
    assert torch.equal(again["state"], d["state"]) and torch.equal(again["human_goal"], d["human_goal"])


def test_interactive_mask_hand_built():
    goals = torch.tensor([[0, 0, 1, 1, 1, 2, 2, 2, 2], [3, 3, 3, 3, 3, 3, 3, 3, 0]])
    m = interactive_mask(goals)
    assert m[0].tolist() == [False, True, True, True, True, True, True, False, False]
    assert m[1].tolist() == [False] * 7 + [True, True]


def test_robot_follows_nominal_law(scene, tiny_data):
    from safefilters.computed_torque import torch_computed_torque

    c = scene.config
    x, g = tiny_data["state"][:, 20], tiny_data["robot_goal"][:, 20]
    u = torch_computed_torque(c.robot, c.robot_gains, x[:, :4], scene.objects[g])
    assert torch.allclose(tiny_data["robot_torque"][:, 20], u.float(), atol=1e-5)


def test_examples_layout(tiny_data):
    cfg = PredictorConfig(kind="cbp")
    ex = dataset_examples(tiny_data, cfg)
    assert ex["features"].shape == (6 * 140, cfg.input_dim)
    i = 3 * 140 + 50  # trajectory 3, t = 50
    f, y = ex["features"][i], ex["targets"][i]
    assert torch.allclose(f[:20].view(10, 2), tiny_data["robot_ee"][3, 41:51])
    assert torch.allclose(f[20:40].view(10, 2), tiny_data["human_ee"][3, 41:51])
    assert torch.allclose(f[52:].view(20, 2), tiny_data["robot_ee"][3, 51:71])
    assert torch.allclose(y[:, :2], tiny_data["human_ee"][3, 51:61] - tiny_data["human_ee"][3, 50])
    assert torch.allclose(y[:, 2:], tiny_data["human_torque"][3, 50:60])
    # before t = 9 the history is padded with the first state
    assert torch.allclose(ex["features"][3 * 140 + 2, :20].view(10, 2)[:8], tiny_data["robot_ee"][3, 0].expand(8, 2))


def test_gmm_nll_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    b, m, h = 7, 5, 10
    logits = torch.randn(b, m, generator=g)
    mean = torch.randn(b, m, h, 4, generator=g)
    std = torch.rand(b, m, h, 4, generator=g) + 0.1
    y = torch.randn(b, h, 4, generator=g)
    D = torch.distributions
    ref = D.MixtureSameFamily(D.Categorical(logits=logits), D.Independent(D.Normal(mean, std), 2))
    assert torch.allclose(gmm_nll(logits, mean, std, y), -ref.log_prob(y), atol=1e-4, rtol=1e-5)


def _brute_bound(logits, mean, std, low, high, z, eps):
    b, m, h, j = mean.shape
    w = torch.softmax(logits, -1)
    lo, hi = torch.empty(b, j), torch.empty(b, j)
    for i in range(b):
        keep = [k for k in range(m) if w[i, k] >= eps or k == int(w[i].argmax())]
        for jj in range(j):
            lows = [min(float(mean[i, k, t, jj] - z * std[i, k, t, jj]) for t in range(h)) for k in keep]
            highs = [max(float(mean[i, k, t, jj] + z * std[i, k, t, jj]) for t in range(h)) for k in keep]
            lo[i, jj] = min(max(min(lows), float(low[jj])), float(high[jj]))
            hi[i, jj] = min(max(max(highs), float(low[jj])), float(high[jj]))
    return lo, hi


def test_bound_against_brute_force_and_inside_box(scene):
    g = torch.Generator().manual_seed(1)
    b, m, h = 40, 5, 10
    logits = 3 * torch.randn(b, m, generator=g)
    mean = 8 * torch.randn(b, m, h, 2, generator=g)
    std = 2 * torch.rand(b, m, h, 2, generator=g) + 0.05
    for z, eps in ((2.0, 0.05), (1.0, 0.3), (3.0, 0.0)):
        lo, hi = control_bound_from_torques(logits, mean, std, scene.human_low, scene.human_high, z, eps)
        rlo, rhi = _brute_bound(logits, mean, std, scene.human_low, scene.human_high, z, eps)
        assert torch.allclose(lo, rlo, atol=1e-5) and torch.allclose(hi, rhi, atol=1e-5)
        assert (lo >= -10).all() and (hi <= 10).all() and (lo <= hi).all()


def test_fast_bound_equals_bound_of_gmm(scene, tiny_data):
    torch.manual_seed(0)
    model = BehaviorPredictor(PredictorConfig(kind="cbp")).eval()
    ex = dataset_examples(tiny_data, model.config)
    model.set_statistics(ex["features"], ex["targets"])
    f = ex["features"][:300]
    with torch.no_grad():
        a = model.bound(f, scene.human_low, scene.human_high)
        gmm = model.predict(f)
        b = control_bound(gmm, scene.human_low, scene.human_high, 2.0, 0.05)
        bel, lo, hi = model.belief_and_bound(f, scene.human_low, scene.human_high)
    assert torch.allclose(a[0], b[0], atol=1e-5) and torch.allclose(a[1], b[1], atol=1e-5)
    assert torch.allclose(lo, b[0], atol=1e-5) and torch.allclose(hi, b[1], atol=1e-5)
    assert torch.allclose(bel, belief_features(gmm), atol=1e-5)


def test_predict_positions_absolute_and_belief(tiny_data):
    torch.manual_seed(0)
    model = BehaviorPredictor(PredictorConfig(kind="marginal")).eval()
    ex = dataset_examples(tiny_data, model.config)
    model.set_statistics(ex["features"], ex["targets"])
    f = ex["features"][:50]
    with torch.no_grad():
        gmm = model.predict(f)
        _, mean, _ = model(f)
    rel = mean[..., :2] * model.y_std[:, :2] + model.y_mean[:, :2]
    assert torch.allclose(gmm.positions - f[:, None, None, 38:40], rel, atol=1e-5)
    bel = belief_features(gmm)
    assert bel.shape == (50, 15)
    assert torch.allclose(bel.view(50, 5, 3)[..., :2], gmm.positions[:, :, -1])
    assert torch.allclose(bel.view(50, 5, 3)[..., 2].sum(-1), torch.ones(50))


def test_cbp_output_depends_on_plan(scene):
    torch.manual_seed(0)
    model = BehaviorPredictor(PredictorConfig(kind="cbp")).eval()
    x = scene.sample_initial_states(4, torch.Generator().manual_seed(0))
    from slide.nominal import nominal_plan

    r, h = scene.end_effectors(x)
    hist = dict(
        robot_hist=r[:, None].expand(4, 10, 2),
        human_hist=h[:, None].expand(4, 10, 2),
        objects=scene.objects,
        classes=scene.object_classes,
    )
    with torch.no_grad():
        p0 = model.predict(make_features(**hist, plan=nominal_plan(scene, x, 20, torch.zeros(4, dtype=torch.long))))
        p3 = model.predict(make_features(**hist, plan=nominal_plan(scene, x, 20, torch.full((4,), 3))))
    assert (p0.mean - p3.mean).abs().max() > 1e-4


@pytest.mark.skipif(not SHIPPED_CBP.exists(), reason="no shipped CBP checkpoint")
def test_shipped_cbp_reacts_to_plans(scene):
    """The trained CBP's predictions differ across robot plans (Fig. 4's claim), at held-out states."""
    model = load_predictor(SHIPPED_CBP)
    data = generate_interactions(scene, DataConfig(trajectories=20, seed=77))
    from comparisons.reports.prediction_tables import cbp_under_plans

    tr = torch.arange(20).repeat_interleave(4)
    st = torch.tensor([10, 30, 60, 90]).repeat(20)
    paths, _ = cbp_under_plans(model, scene, data, tr, st)
    end = paths[:, :, -1]
    spread = torch.cdist(end, end).amax((1, 2))  # (K,) largest distance between two plans' end points
    assert spread.median() > 0.01  # metres


def test_loader_errors_name_file_and_command(tmp_path, scene, tiny_data):
    missing = tmp_path / "nope.pt"
    with pytest.raises(FileNotFoundError, match=r"nope\.pt.*slide train-predictor"):
        load_predictor(missing, scene)
    model = BehaviorPredictor(PredictorConfig(kind="marginal"))
    good = tmp_path / "m.pt"
    save_predictor(
        model,
        good,
        scene_config=scene.config.to_dict(),
        data_config=tiny_data["data_config"],
        train_config=TrainConfig(),
        metrics={},
        command="test",
    )
    assert load_predictor(good, scene, "marginal").config.kind == "marginal"
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match=r"trunc\.pt.*(truncated|unreadable).*slide train-predictor --kind"):
        load_predictor(trunc, scene)
    other = scene.config.to_dict() | {"dt": 0.05}
    bad = tmp_path / "other.pt"
    save_predictor(
        model,
        bad,
        scene_config=other,
        data_config=tiny_data["data_config"],
        train_config=TrainConfig(),
        metrics={},
        command="test",
    )
    with pytest.raises(ValueError, match=r"other\.pt.*different scene.*dt.*slide train-predictor --kind marginal"):
        load_predictor(bad, scene)
    with pytest.raises(ValueError, match=r"holds a marginal predictor.*--kind cbp"):
        load_predictor(good, scene, "cbp")
    # datasets
    with pytest.raises(FileNotFoundError, match=r"d\.pt.*slide data"):
        load_dataset(tmp_path / "d.pt", scene)
    save_dataset({**tiny_data, "scene_config": other}, tmp_path / "d2.pt")
    with pytest.raises(ValueError, match=r"d2\.pt.*different scene.*slide data --trajectories 6 --seed 3"):
        load_dataset(tmp_path / "d2.pt", scene)


def test_tiny_training_reduces_loss(tiny_data):
    torch.manual_seed(0)
    model, metrics = train_predictor(
        tiny_data, "cbp", TrainConfig(epochs=3, batch_size=128, patience=5), progress=False, log=None
    )
    h = metrics["history"]
    assert len(h) == 3 and h[-1]["train_loss"] < h[0]["train_loss"]
    assert metrics["val_trajectories"] == 1 and metrics["train_points"] == 5 * 140
    assert metrics["stop_reason"] == "max epochs"  # no clock by default: every machine trains the same


def test_optional_wall_time_cap_stops_after_the_epoch_that_passes_it(tiny_data):
    assert TrainConfig().max_minutes is None
    _, metrics = train_predictor(
        tiny_data, "marginal", TrainConfig(epochs=3, batch_size=128, max_minutes=0.0), progress=False, log=None
    )
    assert len(metrics["history"]) == 1 and metrics["stop_reason"] == "wall-time cap (0.0 min)"


def test_cli_end_to_end(tmp_path, monkeypatch):
    from comparisons.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["data", "--trajectories", "5", "--seed", "2", "--out", "runs/train.pt"]) == 0
    assert main(["data", "--trajectories", "3", "--seed", "9", "--out", "runs/test.pt"]) == 0
    for kind in ("marginal", "cbp"):
        assert (
            main(
                [
                    "train-predictor",
                    "--kind",
                    kind,
                    "--data",
                    "runs/train.pt",
                    "--out",
                    f"ck/{kind}.pt",
                    "--epochs",
                    "1",
                    "--batch-size",
                    "256",
                ]
            )
            == 0
        )
        meta = json.loads(Path(f"ck/{kind}.meta.json").read_text())
        assert meta["kind"] == kind and "wall_time_s" in meta and meta["command"].startswith("slide train-predictor")
    assert (
        main(
            [
                "eval-predictors",
                "--data",
                "runs/test.pt",
                "--marginal",
                "ck/marginal.pt",
                "--cbp",
                "ck/cbp.pt",
                "--out",
                "res",
            ]
        )
        == 0
    )
    t2 = json.loads(Path("res/table2_prediction_error.json").read_text())
    assert set(t2) == {"marginal", "cbp"}
    for kind in t2:
        assert set(t2[kind]) == {"all", "interactive", "non_interactive"}
        assert set(t2[kind]["all"]) == {"ade", "fde", "bound_size", "points"}
        assert t2[kind]["all"]["points"] == 3 * 140
        assert t2[kind]["interactive"]["points"] + t2[kind]["non_interactive"]["points"] == 3 * 140
    t3 = Path("res/table3_control_bounds.md").read_text()
    assert t3.count("paper") >= 2 and "the full range is 20" in t3 and "clipped to [-10, 10]" in t3
    assert Path("res/fig4_cbp_predictions.png").stat().st_size > 1000
    # a missing checkpoint is one clear line, exit status 2
    assert (
        main(
            [
                "eval-predictors",
                "--data",
                "runs/test.pt",
                "--marginal",
                "ck/none.pt",
                "--cbp",
                "ck/cbp.pt",
                "--out",
                "res",
            ]
        )
        == 2
    )


def test_an_option_added_after_an_artefact_was_saved_counts_as_its_value_from_before():
    from slide.config import ADDED_OPTIONS, speed_limited_scene, viscous_drive_scene
    from slide.data import config_differences

    current = speed_limited_scene().to_dict()  # frictionless, as every arm was before the option
    old = json.loads(json.dumps(current))
    del old["robot"]["joint_friction"]  # written before the option existed
    assert config_differences(old, current, added=ADDED_OPTIONS) == []
    # without it the missing key is a difference, and so is a value other than the one from before
    assert config_differences(old, current) == ["robot.joint_friction: saved <missing> != current [0.0, 0.0]"]
    assert "robot.joint_friction: saved [0.0, 0.0] != current [20.0, 20.0]" in config_differences(
        old, viscous_drive_scene().to_dict(), added=ADDED_OPTIONS
    )
    del old["human_model"]["effort_limit"]  # the human used its whole box before effort_limit existed
    assert config_differences(old, current, added=ADDED_OPTIONS) == []


def test_named_scenes_are_recorded_and_checked(tmp_path, monkeypatch, capsys):
    from comparisons.cli import main
    from slide.config import scene_config
    from slide.data import load_dataset
    from slide.scene import Scene

    monkeypatch.chdir(tmp_path)
    assert main(["data", "--scene", "viscous", "--trajectories", "2", "--out", "v.pt"]) == 0
    data = load_dataset("v.pt", Scene(scene_config("viscous")))
    assert list(data["scene_config"]["robot"]["joint_friction"]) == [20.0, 20.0]
    assert "--scene viscous" in data["command"]
    # the default (fast-robot) scene refuses the viscous dataset, naming the difference
    with pytest.raises(ValueError, match="different scene.*joint_friction"):
        load_dataset("v.pt", Scene())
    assert main(["data", "--scene", "warp", "--trajectories", "2", "--out", "w.pt"]) == 2
    assert "unknown scene 'warp'" in capsys.readouterr().err


def test_table3_names_the_scenes_own_torque_box():
    from comparisons.reports.prediction_tables import table3_markdown

    entry = {"bound_size": [1.0, 2.0], "points": 3}
    res = {k: {s: entry for s in ("all", "interactive", "non_interactive")} for k in ("marginal", "cbp")}
    md = table3_markdown(res, "provenance", "bench", torque_limit=(18.0, 18.0))  # the capable-human scene
    assert "the full range is 36" in md and "clipped to [-18, 18]" in md


def test_bound_steps_limits_the_bounds_horizon_against_the_gmm_path(scene):
    """bound_steps = pred_steps is Eq. 3 itself (0); bound_steps = 1 is Eq. 3-4 on the first predicted
    step only, as the slow path through the predicted mixture computes it."""
    from dataclasses import replace

    from slide.bounds import control_bound_from_torques

    torch.manual_seed(0)
    base = BehaviorPredictor(PredictorConfig(kind="marginal")).eval()
    f = torch.randn(32, base.config.input_dim)
    lo, hi = scene.human_low.float(), scene.human_high.float()

    def copy(**kw):
        m = BehaviorPredictor(replace(base.config, **kw))
        m.load_state_dict(base.state_dict())
        return m.eval()

    full = base.bound(f, lo, hi)
    same = copy(bound_steps=base.config.pred_steps).bound(f, lo, hi)
    assert all(torch.equal(a, b) for a, b in zip(full, same))
    one = copy(bound_steps=1).bound(f, lo, hi)
    g = base.predict(f)
    ref = control_bound_from_torques(g.logits, g.torques[:, :, :1], g.torque_std[:, :, :1], lo, hi)
    for a, b in zip(one, ref):
        torch.testing.assert_close(a, b.float(), rtol=0, atol=2e-3)
    assert torch.all(one[0] >= full[0] - 1e-5) and torch.all(one[1] <= full[1] + 1e-5)  # a sub-horizon: inside
    with pytest.raises(ValueError, match="bound_steps"):
        PredictorConfig(bound_steps=11)
