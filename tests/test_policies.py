"""Reach-avoid policies on the scene: training, export, loading, deployment, belief games, errors."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from slide.belief_games import BeliefGame
from slide.deploy import LearnedValueFilter, PolicyController, RolloutShieldFilter, ShieldedPolicyController
from slide.nominal import nominal_plan
from slide.predictors import BehaviorPredictor, PredictorConfig
from slide.reach_avoid.game import validate_game
from slide.train_policy import load_policy, train_policy


@pytest.fixture(scope="module")
def quick_policy(tmp_path_factory):
    root = tmp_path_factory.mktemp("robust")
    meta = train_policy("robust-ra", root / "run", root / "out", quick=True, progress=False)
    return root, meta


def test_export_has_meta_curve_and_small_policy(quick_policy):
    root, meta = quick_policy
    out = root / "out"
    saved = json.loads((out / "meta.json").read_text())
    assert {"command", "wall_time_s", "commit", "config", "final_metrics"} <= set(saved)
    assert saved["grad_steps"] == meta["grad_steps"] > 0
    assert (out / "learning_curve.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "policy.pt").stat().st_size < (root / "run" / "checkpoint.pt").stat().st_size


def test_loaded_policy_is_a_controller_in_the_box(quick_policy, scene):
    solver, game = load_policy("robust-ra", quick_policy[0] / "out")
    ctrl = PolicyController(solver, game)
    x = scene.sample_initial_states(32, torch.Generator().manual_seed(0)).numpy()
    u = ctrl(x)
    assert u.shape == (32, 2) and np.all(np.isfinite(u)) and np.all(np.abs(u) <= 20.0 + 1e-6)


def test_rerun_without_resume_refuses_and_resume_continues(quick_policy):
    root, meta = quick_policy
    with pytest.raises(ValueError, match="--resume"):
        train_policy("robust-ra", root / "run", root / "out", quick=True, progress=False)
    again = train_policy("robust-ra", root / "run", root / "out2", resume=True, progress=False)
    assert again["grad_steps"] == meta["grad_steps"]  # the schedule was already complete


def test_evaluate_loads_a_policy_dir_other_than_the_shipped_one(quick_policy, scene):
    from comparisons.methods import parse_policy_dirs
    from comparisons.tables import evaluate_methods

    out = str(quick_policy[0] / "out")
    dirs = parse_policy_dirs([f"Robust-RA={out}"])
    assert dirs == {"robust-ra": out}
    results, outcomes = evaluate_methods("robust-ra", "influenceable", 6, 0, scene, progress=False, policy_dirs=dirs)
    assert results["policy_dirs"] == dirs
    # the same trials with that checkpoint loaded by hand give the same outcomes
    from comparisons.evaluate import Trials, run_closed_loop
    solver, game = load_policy("robust-ra", out)
    by_hand = run_closed_loop(scene, PolicyController(solver, game), "influenceable", Trials.sample(scene, 6, 0),
                              progress=False)
    np.testing.assert_array_equal(outcomes["robust-ra"].end_step, by_hand.end_step)


def test_shielded_methods_evaluate_like_any_other(quick_policy, scene):
    from comparisons.methods import DISPLAY, parse_policy_dirs
    from comparisons.tables import evaluate_methods

    dirs = parse_policy_dirs([f"robust-ra-shield={quick_policy[0] / 'out'}"])
    results, outcomes = evaluate_methods("robust-ra-shield", "influenceable", 4, 0, scene, progress=False,
                                         policy_dirs=dirs)
    o = outcomes["robust-ra-shield"]
    assert o.interventions is not None and (o.collision | o.completion | (o.end_step == scene.config.steps)).all()
    assert DISPLAY["slide-shield"] == "SLIDE + shield"


@pytest.mark.parametrize("spec, match", [("robust-ra", "METHOD=DIR"), ("ssa=x", "has no checkpoint"),
                                         ("warp=x", "has no checkpoint")])
def test_bad_policy_dir_specs_are_named(spec, match):
    from comparisons.methods import parse_policy_dirs

    with pytest.raises(ValueError, match=match):
        parse_policy_dirs([spec])


def test_missing_checkpoint_names_the_training_command(tmp_path):
    with pytest.raises(FileNotFoundError, match="slide train-policy --method robust-ra"):
        load_policy("robust-ra", tmp_path)
    (tmp_path / "policy.pt").write_bytes(b"truncated")
    with pytest.raises(FileNotFoundError, match="slide train-policy --method robust-ra"):
        load_policy("robust-ra", tmp_path)
    with pytest.raises(ValueError, match="unknown policy method"):
        load_policy("warp-ra", tmp_path)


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
    f = LearnedValueFilter(solver, game)
    x = scene.sample_initial_states(64, torch.Generator().manual_seed(1))
    nominal = np.random.default_rng(0).uniform(-20, 20, (64, 2))
    action, rep = f.filter(x.numpy(), nominal)
    obs = game.observe(x)
    u_adv = solver.adversary_policy(obs, *game.adversary_box(x))
    q = solver.value(obs, torch.as_tensor(nominal, dtype=torch.float32), u_adv).numpy()
    np.testing.assert_array_equal(rep.fallback_used, q > 0)
    np.testing.assert_allclose(action[~rep.fallback_used], nominal[~rep.fallback_used])
    np.testing.assert_allclose(action[rep.fallback_used], solver.robot_policy(obs).numpy()[rep.fallback_used], atol=1e-6)


def test_rollout_shield_one_step_margin_is_the_scene_step_against_the_adversary(quick_policy, scene):
    """With a one-step horizon the imagined margin is max(g(x), g(x')) for x' the scene's own step
    under the tested torque and the adversary's reply in the game's box."""
    solver, game = load_policy("robust-ra", quick_policy[0] / "out")
    f = RolloutShieldFilter(solver, game, horizon_s=scene.config.dt)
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
    ctrl = ShieldedPolicyController(solver, game)
    x = scene.sample_initial_states(256, torch.Generator().manual_seed(3))
    x[:, [2, 3, 6, 7]] = 4.0 * (2 * torch.rand(256, 4, generator=torch.Generator().manual_seed(4), dtype=x.dtype) - 1)
    u = ctrl(x.numpy())
    rep = ctrl.last_report
    bare = PolicyController(solver, game)(x.numpy())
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
        RolloutShieldFilter(solver, game, horizon_s=0.0)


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
    torch.testing.assert_close(s2[:, 8 + 18:8 + 20], r_now)
    torch.testing.assert_close(s2[:, -2:], h_now)
    torch.testing.assert_close(s2[:, 8:8 + 18], s[:, 10:8 + 20])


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
    torch.testing.assert_close(compiled(x), vm(x), rtol=0, atol=1e-12)
    assert list(tmp_path.iterdir()) == []


def test_compiled_plan_falls_back_loudly_without_a_compiler(scene, monkeypatch):
    """With no C compiler the plan warns once and runs in CasADi's virtual machine."""
    import warnings

    from slide import casadi_batch, nominal

    x = scene.sample_initial_states(5, torch.Generator().manual_seed(0))
    vm = nominal.NominalPlan(scene, 3, 2)
    monkeypatch.setitem(casadi_batch.JIT_OPTIONS, "compiler", "/nonexistent/cc")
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


def test_cli_seed_sets_the_solver_seed_and_is_recorded(tmp_path, capsys):
    from comparisons.cli import main

    out = tmp_path / "out"
    assert main(["train-policy", "--method", "robust-ra", "--quick", "--seed", "3",
                 "--run-dir", str(tmp_path / "run"), "--out", str(out)]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["config"]["solver"]["seed"] == 3 and "--seed 3" in meta["command"]
    assert main(["train-policy", "--method", "robust-ra", "--quick", "--seed", "3", "--resume",
                 "--run-dir", str(tmp_path / "run"), "--out", str(out)]) == 2
    assert "keeps its own config" in capsys.readouterr().err
    for flags in (["--gamma-end", "0.95"], ["--deterministic-robot-target"]):
        assert main(["train-policy", "--method", "robust-ra", "--quick", *flags, "--resume",
                     "--run-dir", str(tmp_path / "run"), "--out", str(out)]) == 2
        assert "keeps its own config" in capsys.readouterr().err
    # a discount the schedule cannot anneal to is refused by name, before anything is written
    assert main(["train-policy", "--method", "robust-ra", "--quick", "--gamma-end", "1.0",
                 "--run-dir", str(tmp_path / "run2"), "--out", str(tmp_path / "out2")]) == 2
    assert "gamma" in capsys.readouterr().err and not (tmp_path / "out2").exists()


def _flag_pairs(command: str) -> list[str]:
    """A recorded command's flags, each with its value if it has one ("--seed 3", "--quick")."""
    words = command.split()
    return [f"{w} {words[i + 1]}" if i + 1 < len(words) and not words[i + 1].startswith("--") else w
            for i, w in enumerate(words) if w.startswith("--")]


def test_cli_exports_the_robot_ema_and_re_exports_the_final_robot(tmp_path, capsys):
    from comparisons.cli import main

    run, out = tmp_path / "run", tmp_path / "ema"
    assert main(["train-policy", "--method", "robust-ra", "--quick", "--ema-robot", "0.5", "--ema-robot-acts",
                 "--deploy-ema", "--run-dir", str(run), "--out", str(out)]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["robot_ema"] == {"rate": 0.5} and meta["config"]["solver"]["ema_robot_acts"]
    assert {"--ema-robot 0.5", "--ema-robot-acts", "--deploy-ema"} <= set(_flag_pairs(meta["command"]))
    ckpt = torch.load(run / "checkpoint.pt", weights_only=True)
    exported = torch.load(out / "policy.pt", weights_only=True)
    got = exported["nets"]["robot"]
    assert all(torch.equal(got[k], ckpt["robot_ema"][k]) for k in got)
    assert exported["robot_ema"] is None and exported["robot_snapshots"] == []  # the run's checkpoint keeps them
    assert not all(torch.equal(got[k], ckpt["nets"]["robot"][k]) for k in got)
    # --average-robot 0 on a re-export deploys the final robot of the same run
    assert main(["train-policy", "--method", "robust-ra", "--run-dir", str(run), "--out", str(tmp_path / "final"),
                 "--resume", "--export-only", "--average-robot", "0"]) == 0
    final_meta = json.loads((tmp_path / "final" / "meta.json").read_text())
    assert "robot_ema" not in final_meta and not final_meta["config"]["solver"]["deploy_ema"]
    final = torch.load(tmp_path / "final" / "policy.pt", weights_only=True)["nets"]["robot"]
    assert all(torch.equal(final[k], ckpt["nets"]["robot"][k]) for k in final)
    # a run trained without the EMA cannot deploy one, and says so
    assert main(["train-policy", "--method", "robust-ra", "--quick", "--run-dir", str(tmp_path / "plain"),
                 "--out", str(tmp_path / "plain-out")]) == 0
    capsys.readouterr()
    assert main(["train-policy", "--method", "robust-ra", "--run-dir", str(tmp_path / "plain"),
                 "--out", str(tmp_path / "x"), "--resume", "--export-only", "--deploy-ema"]) == 2
    assert "ema_robot > 0" in capsys.readouterr().err and not (tmp_path / "x").exists()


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


def test_a_policy_trained_with_a_failure_buffer_is_loaded_with_it(tmp_path):
    from comparisons.cli import main

    out = tmp_path / "out"
    assert main(["train-policy", "--method", "robust-ra", "--quick", "--failure-buffer", "0.02",
                 "--run-dir", str(tmp_path / "run"), "--out", str(out)]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["config"]["game"]["failure_buffer"] == 0.02 and "--failure-buffer 0.02" in meta["command"]
    assert load_policy("robust-ra", out)[1].failure_buffer == 0.02


def test_cli_trains_on_a_named_scene_with_its_predictors_and_a_failure_penalty(tmp_path, capsys):
    # a viscous-scene SLIDE policy with its own predictors: the meta records the scene, the
    # penalty, the predictors and a command that names them; it loads on its scene (finding the
    # recorded predictors, none lying beside it) and is refused on the default
    from comparisons.cli import main
    from slide.config import viscous_drive_scene

    predictors = tmp_path / "viscous-predictors"
    shutil.copytree(Path(__file__).resolve().parents[1] / "paper_results/checkpoints/viscous/predictors", predictors)
    out = tmp_path / "set" / "slide"
    assert main(["train-policy", "--method", "slide", "--quick", "--scene", "viscous", "--failure-penalty", "0.3",
                 "--propagate-failure", "--gamma-end", "0.95", "--terminal-margin", "0.2", "--deterministic-robot-target",
                 "--mean-action-share", "0.25", "--mean-rows-n-step", "3", "--margin-shaping", "0.05",
                 "--greedy-actor-weight", "0.1", "--select-robot", "--predictors", str(predictors),
                 "--run-dir", str(tmp_path / "run"), "--out", str(out)]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["config"]["solver"]["failure_penalty"] == 0.3 and meta["config"]["solver"]["propagate_failure"]
    assert meta["config"]["solver"]["gamma_end"] == 0.95 and "--gamma-end 0.95" in meta["command"]
    assert meta["config"]["solver"]["terminal_margin"] == 0.2 and "--terminal-margin 0.2" in meta["command"]
    assert meta["config"]["game"]["scene"]["robot"]["joint_friction"] == [20.0, 20.0]
    assert "--scene viscous" in meta["command"] and "--failure-penalty 0.3" in meta["command"]
    assert "--propagate-failure" in meta["command"] and "--deterministic-robot-target" in meta["command"]
    assert meta["config"]["solver"]["deterministic_robot_target"]
    assert meta["config"]["solver"]["mean_action_share"] == 0.25 and "--mean-action-share 0.25" in meta["command"]
    assert meta["config"]["solver"]["mean_rows_n_step"] == 3 and "--mean-rows-n-step 3" in meta["command"]
    assert meta["config"]["solver"]["margin_shaping"] == 0.05 and "--margin-shaping 0.05" in meta["command"]
    assert meta["config"]["solver"]["greedy_actor_weight"] == 0.1 and "--greedy-actor-weight 0.1" in meta["command"]
    assert meta["config"]["solver"]["select_robot"] and "--select-robot" in meta["command"]
    # the export deploys the chosen robot: the run's snapshot of that step (or its final robot)
    sel = meta["robot_selection"]
    assert [c["born"] for c in sel["candidates"]] == [60, 80, 100] and sel["final_born"] == 100
    assert sel["chosen_born"] == max(sel["candidates"], key=lambda c: (c["score"], c["born"]))["born"]
    run = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    want = ({m["born"]: m["actor"] for m in run["robot_snapshots"]} | {100: run["nets"]["robot"]})[sel["chosen_born"]]
    got = torch.load(out / "policy.pt", weights_only=True)
    assert got["robot_snapshots"] == [] and got["nets"]["robot"].keys() == want.keys()
    assert all(torch.equal(got["nets"]["robot"][k], want[k]) for k in want)
    # an export of the same run may choose its robot again: the weight average of the last two
    assert main(["train-policy", "--method", "slide", "--scene", "viscous", "--predictors", str(predictors),
                 "--run-dir", str(tmp_path / "run"), "--out", str(tmp_path / "avg"), "--resume", "--export-only",
                 "--average-robot", "2"]) == 0
    avg_meta = json.loads((tmp_path / "avg" / "meta.json").read_text())
    assert avg_meta["robot_average"] == {"k": 2, "averaged_borns": [80, 100]} and "robot_selection" not in avg_meta
    assert avg_meta["config"]["solver"]["average_robot"] == 2 and not avg_meta["config"]["solver"]["select_robot"]
    avg = torch.load(tmp_path / "avg" / "policy.pt", weights_only=True)["nets"]["robot"]
    snap80 = {m["born"]: m["actor"] for m in run["robot_snapshots"]}[80]
    assert all(torch.allclose(avg[k], (snap80[k] + run["nets"]["robot"][k]) / 2, rtol=0, atol=1e-7) for k in avg)
    capsys.readouterr()
    assert main(["train-policy", "--method", "slide", "--scene", "viscous", "--predictors", str(predictors),
                 "--run-dir", str(tmp_path / "run"), "--resume", "--export-only", "--seed", "3"]) == 2
    assert "start a new run" in capsys.readouterr().err
    assert meta["predictor_dir"] == str(predictors)
    solver, game = load_policy("slide", out, viscous_drive_scene())
    assert solver.cfg.failure_penalty == 0.3 and solver.cfg.propagate_failure
    assert game.scene.config == viscous_drive_scene()
    with pytest.raises(ValueError, match="different scene"):
        load_policy("slide", out)
    # the default scene's predictors are refused on the viscous scene, naming the scene
    capsys.readouterr()
    assert main(["train-policy", "--method", "slide", "--quick", "--scene", "viscous",
                 "--run-dir", str(tmp_path / "run2"), "--out", str(tmp_path / "o2")]) == 2
    assert "different scene" in (err := capsys.readouterr().err) and "--predictors DIR" in err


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
