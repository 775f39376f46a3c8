"""Reach-avoid policies on the scene: training, export, loading, deployment, belief games, errors."""

import hashlib
import json
import shutil

import numpy as np
import pytest
import torch

from slide.belief_games import BeliefGame
from slide.deploy import (
    GameTracker,
    LearnedValueFilter,
    RolloutShieldFilter,
    policy_controller,
    shielded_policy_controller,
)
from slide.io import ArtifactError
from slide.nominal import nominal_plan
from slide.policy_io import load_policy
from slide.predictors import BehaviorPredictor, PredictorConfig
from slide.reach_avoid.game import validate_game
from slide.train_policy import TrainRun, train_policy

# the session's quick Robust-RA run (tests/conftest.py) trained once, on one worker
pytestmark = pytest.mark.xdist_group("quick-robust-run")


@pytest.fixture(scope="module")
def quick_policy(quick_robust_run):
    """The session's quick Robust-RA run (conftest.quick_robust_run) and its export's meta."""
    return quick_robust_run, json.loads((quick_robust_run / "out" / "meta.json").read_text())


def test_export_holds_the_deployed_networks_its_checksum_and_the_command(quick_policy):
    root, meta = quick_policy
    out, run = root / "out", root / "run"
    assert {"command", "wall_time_s", "commit", "config", "final_metrics", "policy_sha256"} <= set(meta)
    assert meta["grad_steps"] == meta["schedule_steps"] == 100
    assert meta["policy_sha256"] == hashlib.sha256((out / "policy.pt").read_bytes()).hexdigest()
    assert (out / "learning_curve.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "metrics.jsonl").read_bytes() == (run / "metrics.jsonl").read_bytes()
    # the export: actors and critic, equal to the run's final ones; none of the training state
    exported = torch.load(out / "policy.pt", weights_only=True)
    ckpt = torch.load(run / "checkpoint.pt", weights_only=True)
    assert set(exported["nets"]) == {"critic", "robot", "adversary"}
    assert not {"optim", "leaderboard", "robot_snapshots", "train"} & set(exported) and ckpt["leaderboard"]
    for net in ("critic", "robot", "adversary"):
        assert all(torch.equal(exported["nets"][net][k], v) for k, v in ckpt["nets"][net].items())
    # the command is regenerated from the config: the preset and nothing that differs from it
    assert (
        meta["command"]
        == f"slide train-policy --method robust-ra --preset quick --run-dir {run} --out {out} --threads 1"
    )
    assert json.loads((run / "run.json").read_text())["command"] == meta["command"]


def test_loaded_policy_is_a_controller_in_the_box(quick_policy, scene):
    solver, game = load_policy("robust-ra", quick_policy[0] / "out")
    ctrl = policy_controller(solver, game)
    x = scene.sample_initial_states(32, torch.Generator().manual_seed(0)).numpy()
    u = ctrl(x)
    assert u.shape == (32, 2) and np.all(np.isfinite(u)) and np.all(np.abs(u) <= 20.0 + 1e-6)


def test_rerun_without_resume_refuses_and_resume_continues(quick_policy, tmp_path):
    root, meta = quick_policy
    run = tmp_path / "run"
    shutil.copytree(root / "run", run)
    with pytest.raises(ValueError, match="--resume"):
        train_policy(TrainRun("robust-ra", run, tmp_path / "o", quick=True, progress=False))
    again = train_policy(TrainRun("robust-ra", run, tmp_path / "out2", resume=True, progress=False))
    assert again["grad_steps"] == meta["grad_steps"]  # the schedule was already complete
    # the resumed run's meta keeps the command that started it (the copied run.json's)
    assert again["command"] == meta["command"]
    a, b = (torch.load(d / "policy.pt", weights_only=True)["nets"] for d in (tmp_path / "out2", root / "out"))
    assert all(torch.equal(a[net][k], v) for net in b for k, v in b[net].items())


def test_evaluate_loads_a_policy_dir_other_than_the_shipped_one(quick_policy, scene):
    from comparisons.methods import parse_policy_dirs
    from comparisons.reports.tables import evaluate_methods

    out = str(quick_policy[0] / "out")
    dirs = parse_policy_dirs([f"Robust-RA={out}"])
    assert dirs == {"robust-ra": out}
    results, outcomes = evaluate_methods("robust-ra", "influenceable", 6, 0, scene, progress=False, policy_dirs=dirs)
    assert results["policy_dirs"] == dirs
    # the same trials with that checkpoint loaded by hand give the same outcomes
    from comparisons.evaluate import Trials, run_closed_loop

    solver, game = load_policy("robust-ra", out)
    by_hand = run_closed_loop(
        scene, policy_controller(solver, game), "influenceable", Trials.sample(scene, 6, 0), progress=False
    )
    np.testing.assert_array_equal(outcomes["robust-ra"].end_step, by_hand.end_step)


def test_shielded_methods_evaluate_like_any_other(quick_policy, scene):
    from comparisons.methods import DISPLAY, parse_policy_dirs
    from comparisons.reports.tables import evaluate_methods

    dirs = parse_policy_dirs([f"robust-ra-shield={quick_policy[0] / 'out'}"])
    results, outcomes = evaluate_methods(
        "robust-ra-shield", "influenceable", 4, 0, scene, progress=False, policy_dirs=dirs
    )
    o = outcomes["robust-ra-shield"]
    assert o.interventions is not None and (o.collision | o.completion | (o.end_step == scene.config.steps)).all()
    assert DISPLAY["slide-shield"] == "SLIDE + shield"


@pytest.mark.parametrize(
    "spec, match", [("robust-ra", "METHOD=DIR"), ("ssa=x", "has no checkpoint"), ("warp=x", "has no checkpoint")]
)
def test_bad_policy_dir_specs_are_named(spec, match):
    from comparisons.methods import parse_policy_dirs

    with pytest.raises(ValueError, match=match):
        parse_policy_dirs([spec])


def test_missing_checkpoint_names_the_training_command(tmp_path):
    with pytest.raises(FileNotFoundError, match="slide train-policy --method robust-ra"):
        load_policy("robust-ra", tmp_path)
    (tmp_path / "policy.pt").write_bytes(b"truncated")
    with pytest.raises(ArtifactError, match="slide train-policy --method robust-ra"):  # there, but unusable
        load_policy("robust-ra", tmp_path)
    with pytest.raises(ValueError, match="unknown policy method"):
        load_policy("warp-ra", tmp_path)


@pytest.mark.parametrize("damage", ["flip", "empty", "cut"])
def test_an_altered_export_is_refused_naming_the_file_and_the_command(quick_policy, tmp_path, damage):
    root, meta = quick_policy
    out = tmp_path / "robust-ra"
    shutil.copytree(root / "out", out)
    data = (out / "policy.pt").read_bytes()
    (out / "policy.pt").write_bytes(
        {"flip": data[:-9] + bytes([data[-9] ^ 1]) + data[-8:], "empty": b"", "cut": data[: len(data) // 2]}[damage]
    )
    with pytest.raises(ArtifactError) as e:
        load_policy("robust-ra", out)
    msg = str(e.value)
    assert "\n" not in msg and str(out / "policy.pt") in msg and "does not match its meta.json" in msg
    assert f"regenerate it with `{meta['command']}`" in msg


def test_a_policy_from_another_scene_is_refused_naming_the_difference(quick_policy, tmp_path):
    import shutil

    from slide.config import SceneConfig, speed_limited_scene, viscous_drive_scene

    out = tmp_path / "robust-ra"
    shutil.copytree(quick_policy[0] / "out", out)
    load_policy("robust-ra", out)  # its own scene: fine
    with pytest.raises(ValueError, match=r"different scene \(robot.joint_friction.*slide evaluate --scene"):
        load_policy("robust-ra", out, viscous_drive_scene())
    # a meta.json written before joint friction existed reads it as 0 (frictionless), not as today's
    # default: such a policy belongs to the frictionless speed-limited scene, and the default refuses it
    meta = json.loads((out / "meta.json").read_text())
    meta["config"]["game"]["scene"] = json.loads(json.dumps(speed_limited_scene().to_dict()))
    for arm in ("robot", "human"):
        del meta["config"]["game"]["scene"][arm]["joint_friction"]
    (out / "meta.json").write_text(json.dumps(meta))
    solver, game = load_policy("robust-ra", out, speed_limited_scene())
    assert game.scene.config == speed_limited_scene() != SceneConfig()
    with pytest.raises(ValueError, match="different scene.*joint_friction: saved \\[0.0, 0.0\\]"):
        load_policy("robust-ra", out)


def test_value_filter_switches_where_the_critic_says(quick_policy, scene):
    solver, game = load_policy("robust-ra", quick_policy[0] / "out")
    tracker = GameTracker(game)
    f = LearnedValueFilter(solver, tracker)
    x = scene.sample_initial_states(64, torch.Generator().manual_seed(1))
    nominal = np.random.default_rng(0).uniform(-20, 20, (64, 2))
    tracker.update(x.numpy())
    action, rep = f.filter(x.numpy(), nominal)
    obs = game.observe(x)
    u_adv = solver.adversary_policy(obs, *game.adversary_box(x))
    q = solver.value(obs, torch.as_tensor(nominal, dtype=torch.float32), u_adv).numpy()
    np.testing.assert_array_equal(rep.fallback_used, q > 0)
    np.testing.assert_allclose(action[~rep.fallback_used], nominal[~rep.fallback_used])
    np.testing.assert_allclose(
        action[rep.fallback_used], solver.robot_policy(obs).numpy()[rep.fallback_used], atol=1e-6
    )


def test_rollout_shield_one_step_margin_is_the_scene_step_against_the_adversary(quick_policy, scene):
    """With a one-step horizon the imagined margin is max(g(x), g(x')) for x' the scene's own step
    under the tested torque and the adversary's reply in the game's box."""
    solver, game = load_policy("robust-ra", quick_policy[0] / "out")
    f = RolloutShieldFilter(solver, GameTracker(game), horizon_s=scene.config.dt)
    x = scene.sample_initial_states(16, torch.Generator().manual_seed(2))
    u = torch.as_tensor(np.random.default_rng(1).uniform(-20, 20, (16, 2)))
    obs = game.observe(x)
    lo, hi = game.adversary_box(x)
    x_next = scene.step(x, u, solver.adversary_policy(obs, lo, hi).double())
    want = torch.maximum(scene.failure_margin(x), scene.failure_margin(x_next))
    got = f.imagined_margin(x, u, obs[:, 24:], lo, hi)
    torch.testing.assert_close(got, want.double(), rtol=0, atol=1e-6)


def test_shielded_policy_keeps_clear_of_its_adversary_where_it_does_not_fall_back(quick_policy, scene):
    """Rolled out by hand for 1 s against the adversary it imagines (first the shield's torque, then the
    policy), the shielded policy stays collision-free wherever it did not report a fallback, and it
    intervened exactly where the bare policy's own rollout collides. Fast-moving starts, so some do."""
    solver, game = load_policy("robust-ra", quick_policy[0] / "out")
    ctrl = shielded_policy_controller(solver, game)
    x = scene.sample_initial_states(256, torch.Generator().manual_seed(3))
    x[:, [2, 3, 6, 7]] = 4.0 * (2 * torch.rand(256, 4, generator=torch.Generator().manual_seed(4), dtype=x.dtype) - 1)
    u = ctrl(x.numpy())
    rep = ctrl.last_report
    bare = policy_controller(solver, game)(x.numpy())
    assert np.all(np.abs(u) <= 20.0) and np.all(np.isfinite(u))
    np.testing.assert_allclose(u[~rep.intervened], bare[~rep.intervened], atol=1e-6)

    def rollout_by_hand(first):
        xi, worst = x.clone(), scene.failure_margin(x)
        for k in range(10):
            obs = game.observe(xi)
            u_r = torch.as_tensor(first) if k == 0 else solver.robot_policy(obs).double()
            xi = scene.step(xi, u_r, solver.adversary_policy(obs, *game.adversary_box(xi)).double())
            worst = torch.maximum(worst, scene.failure_margin(xi))
        return worst.numpy()

    np.testing.assert_array_equal(rep.intervened, rollout_by_hand(bare) > 0)
    assert np.all(rollout_by_hand(u)[~rep.fallback_used] <= 1e-9)
    assert (rep.intervened & ~rep.fallback_used).any() and rep.fallback_used.any()
    with pytest.raises(ValueError, match="horizon_s must be at least one control period"):
        RolloutShieldFilter(solver, GameTracker(game), horizon_s=0.0)


@pytest.mark.parametrize("kind", ["marginal", "cbp"])
def test_belief_game_contract(kind, scene):
    game = BeliefGame(BehaviorPredictor(PredictorConfig(kind=kind)))
    validate_game(game, n=6)
    s = game.reset(6, torch.Generator().manual_seed(0))
    obs = game.observe(s)
    assert obs.shape == (6, 39)
    lo, hi = game.adversary_box(s)
    assert torch.all(lo >= -10) and torch.all(hi <= 10) and torch.all(lo <= hi)
    # the history advances by one step with the new end effectors
    s2 = game.step(s, torch.zeros(6, 2), torch.zeros(6, 2))
    r_now, h_now = scene.end_effectors(s2[:, :8])
    torch.testing.assert_close(s2[:, 8 + 18 : 8 + 20], r_now)
    torch.testing.assert_close(s2[:, -2:], h_now)
    torch.testing.assert_close(s2[:, 8 : 8 + 18], s[:, 10 : 8 + 20])


def test_cbp_features_carry_the_nominal_plan_to_the_closest_object(scene):
    game = BeliefGame(BehaviorPredictor(PredictorConfig(kind="cbp")))
    s = game.reset(5, torch.Generator().manual_seed(2))
    plan = game.features(s)[:, -40:].view(5, 20, 2).double()
    ref = nominal_plan(scene, s[:, :8], 20)  # the scene's own integrator (8 substeps, not 4)
    assert (plan - ref).norm(dim=-1).max() < 0.01


def test_belief_is_recomputed_after_the_state_changes():
    game = BeliefGame(BehaviorPredictor(PredictorConfig(kind="marginal")))
    s = game.reset(4, torch.Generator().manual_seed(3))
    a = game.observe(s).clone()
    s[:, 8:28] += 0.05  # in place: the robot's history moved
    assert not torch.allclose(game.observe(s)[:, 24:], a[:, 24:])


def test_cbp_game_stays_finite_under_random_torques():
    """Random exploration spins the light forearm fast; the coarse plan must never leak NaN."""
    game = BeliefGame(BehaviorPredictor(PredictorConfig(kind="cbp")))
    gen = torch.Generator().manual_seed(0)
    s = game.reset(256, gen)
    for _ in range(15):
        lo, hi = game.adversary_box(s)
        assert torch.isfinite(game.observe(s)).all() and torch.isfinite(lo).all() and torch.isfinite(hi).all()
        u = torch.rand(256, 2, generator=gen) * 40 - 20
        s = game.step(s, u, lo + torch.rand(256, 2, generator=gen) * (hi - lo))


@pytest.mark.parametrize("scene_name", ["fast-robot", "viscous", "capable-human-14"])
def test_casadi_plan_is_the_torch_rollout(scene_name):
    """The belief game's plan (one CasADi Function of the whole rollout) against the torch rollout
    of the same law with the same integrator, on scenes with and without drive friction and speed
    limits, toward the closest object and toward a given one."""
    from slide.config import scene_config
    from slide.nominal import NominalPlan, nominal_plan
    from slide.scene import Scene

    scene = Scene(scene_config(scene_name))
    x = scene.sample_initial_states(7, torch.Generator().manual_seed(4))
    x[:, 2:4] += torch.randn(7, 2, generator=torch.Generator().manual_seed(5), dtype=x.dtype)  # moving arms
    plan = NominalPlan(scene, 20, 6)
    torch.testing.assert_close(plan(x), nominal_plan(scene, x, 20, substeps=6), rtol=0, atol=1e-9)
    goal = torch.tensor([3, 0, 1, 2, 3, 0, 1])
    torch.testing.assert_close(plan(x, goal), nominal_plan(scene, x, 20, goal, substeps=6), rtol=0, atol=1e-9)
    assert plan(x[:0]).shape == (0, 20, 2)


@pytest.mark.skipif(shutil.which("gcc") is None, reason="CasADi's shell compiler calls gcc")
def test_compiled_plan_gives_the_virtual_machines_numbers(scene, tmp_path, monkeypatch):
    """Compiled to C, the plan gives the virtual machine's numbers and writes nothing into the
    working directory."""
    from slide import nominal

    monkeypatch.chdir(tmp_path)
    nominal._plan_function.cache_clear()  # compile here, not in an earlier test's process state

    x = scene.sample_initial_states(5, torch.Generator().manual_seed(0))
    vm = nominal.NominalPlan(scene, 3, 2)
    compiled = nominal.NominalPlan(scene, 3, 2, jit=True)
    assert compiled.compiled and not vm.compiled
    assert torch.equal(compiled(x), vm(x))  # bitwise: deployment switches between the two by batch size
    assert list(tmp_path.iterdir()) == []


def test_compiled_plan_falls_back_loudly_without_a_compiler(scene, monkeypatch):
    """With no C compiler the plan warns once and runs in CasADi's virtual machine."""
    import warnings

    from slide import nominal

    x = scene.sample_initial_states(5, torch.Generator().manual_seed(0))
    vm = nominal.NominalPlan(scene, 3, 2)
    monkeypatch.setenv("CC", "/nonexistent/cc")
    nominal._plan_function.cache_clear()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fallback = [nominal.NominalPlan(scene, 3, 2, jit=True) for _ in range(2)]
        assert sum("compiling nominal_plan to C failed" in str(w.message) for w in caught) == 1
        assert not fallback[0].compiled
        torch.testing.assert_close(fallback[1](x), vm(x), rtol=0, atol=0)
    finally:
        nominal._plan_function.cache_clear()


def test_failure_buffer_moves_the_games_failure_boundary_by_exactly_the_buffer(scene):
    from slide.games import ArmGame

    x = scene.sample_initial_states(64, torch.Generator().manual_seed(0))
    distance = scene.min_capsule_distance(x)  # the scene's collision test: distance < 0
    buffered = ArmGame(failure_buffer=0.03)
    torch.testing.assert_close(buffered.failure_margin(x), (0.03 - distance).float())
    torch.testing.assert_close(ArmGame().failure_margin(x), (-distance).float())
    assert buffered.config_dict()["failure_buffer"] == 0.03
    for bad in (-0.01, float("nan")):
        with pytest.raises(ValueError, match="failure_buffer"):
            ArmGame(failure_buffer=bad)


@pytest.mark.parametrize("scene_name", ["fast-robot", "speed-limited", "capable-human-14"])
def test_compiled_scene_step_is_the_torch_step(scene_name):
    """The training games' scene step (one CasADi Function, each arm with its own drives) against
    `Scene.step` in torch, torques beyond the boxes included (both clip them)."""
    from slide.config import scene_config
    from slide.scene import CompiledSceneStep, Scene

    config = scene_config(scene_name)
    scene, gen = Scene(config), torch.Generator().manual_seed(6)
    x = scene.sample_initial_states(9, gen)
    x[:, [2, 3, 6, 7]] += 3 * torch.randn(9, 4, generator=gen, dtype=x.dtype)
    u_r, u_h = 30 * torch.randn(9, 2, generator=gen), 30 * torch.randn(9, 2, generator=gen)
    step = CompiledSceneStep(config, jit=False)
    for _ in range(5):
        x_next = scene.step(x, u_r, u_h)
        torch.testing.assert_close(step(x, u_r, u_h), x_next, rtol=0, atol=1e-10)
        x = x_next
    assert step(x[:0], u_r[:0], u_h[:0]).shape == (0, 8)
