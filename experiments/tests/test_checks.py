"""The diagnostic scripts' measurements against closed-form bounds."""

import importlib.util
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from safefilters.arm_torch import TorchArm
from slide.scene import Scene

EXPERIMENTS = Path(__file__).resolve().parents[1]
REPO = EXPERIMENTS.parent

_spec = importlib.util.spec_from_file_location("bound_binding_check", EXPERIMENTS / "bound_binding_check.py")
bound_binding_check = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bound_binding_check)


def test_box_actions_are_the_corners_edges_and_centre():
    lo, hi = torch.tensor([[-2.0, 0.0]]), torch.tensor([[4.0, 1.0]])
    a = bound_binding_check.box_actions(lo, hi)[0]
    assert a.shape == (9, 2)
    assert {tuple(r) for r in a.tolist()} == {(x, y) for x in (-2.0, 1.0, 4.0) for y in (0.0, 0.5, 1.0)}


def test_joint_reach_respects_the_speed_limit_and_grows_with_the_box():
    from slide.config import speed_limited_scene

    c = speed_limited_scene()
    scene = Scene(c)
    x = torch.tensor([[0.4, 1.0, 0.0, 0.0], [1.2, -0.8, 0.0, 0.0]], dtype=torch.float64)
    full = bound_binding_check.box_actions(scene.human_low[None].expand(2, 2), scene.human_high[None].expand(2, 2))
    limited = bound_binding_check.joint_reach(TorchArm(c.human), x, full, c.dt, c.substeps)
    # from rest, a joint limited to w rad/s moves at most w * 1 s either way: area <= (2 w)^2
    w = c.human.max_joint_speed
    assert (limited <= 4 * w[0] * w[1] + 1e-9).all() and (limited > 0.5 * 4 * w[0] * w[1]).all()
    # a zero-width box at zero torque leaves a resting arm where it is
    zero = torch.zeros(2, 9, 2, dtype=torch.float64)
    assert (bound_binding_check.joint_reach(TorchArm(c.human), x, zero, c.dt, c.substeps) < 1e-12).all()
    # without the limit the same box reaches farther
    free = bound_binding_check.joint_reach(TorchArm(replace(c.human, max_joint_speed=None)), x, full, c.dt, c.substeps)
    assert (free > limited).all()


def test_wait_then_go_fractions_partition_the_trials_and_a_4_s_hold_never_reaches_early():
    spec = importlib.util.spec_from_file_location("wait_then_go_check", EXPERIMENTS / "wait_then_go_check.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    results = mod.main(["--trials", "8", "--waits", "0,100"])
    for reach, fail, timeout in results.values():
        assert abs(reach + fail + timeout - 1) < 1e-6
    # a robot that holds still for longer than the episode never reaches an object
    assert results["wait 100.0 s then nominal"][0] == 0.0 and results["retreat 100.0 s then nominal"][0] == 0.0


def test_value_certificate_check_partitions_the_trials_and_matches_evaluate(tmp_path):
    # on the viscous archive: certified and uncertified starts partition the trials, and the
    # script's collisions are those of `slide evaluate` on the same scene, trials and seed
    import json

    from comparisons.cli import main as cli

    root = REPO
    spec = importlib.util.spec_from_file_location("value_certificate_check", EXPERIMENTS / "value_certificate_check.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    policy = str(root / "paper_results/checkpoints/viscous/robust-ra")
    r = mod.main(["--scene", "viscous", "--policy-dir", policy, "--trials", "40", "--seed", "3"])
    assert r["certified"] + r["uncertified"] == 40
    assert r["certified_collided"] + r["uncertified_collided"] == r["collisions"]
    out = tmp_path / "r.json"
    assert (
        cli(
            [
                "evaluate",
                "--scene",
                "viscous",
                "--methods",
                "robust-ra",
                "--policy-dir",
                f"robust-ra={policy}",
                "--trials",
                "40",
                "--seed",
                "3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert json.loads(out.read_text())["methods"]["robust-ra"]["collision_rate"] == r["collisions"] / 40


def test_value_bins_partition_the_starts_by_hand_and_bad_edges_are_refused():
    spec = importlib.util.spec_from_file_location("value_certificate_check", EXPERIMENTS / "value_certificate_check.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    v0 = np.array([-0.2, 0.0, 0.3, 0.5, 0.9, 1.7])
    bins = mod.value_bins(v0, mod.parse_edges("1,0,0.5"))
    # by hand: (-inf, 0] holds -0.2 and 0.0; (0, 0.5] 0.3 and 0.5; (0.5, 1] 0.9; (1, inf] 1.7
    assert {k: v.nonzero()[0].tolist() for k, v in bins.items()} == {
        "(-inf, 0]": [0, 1],
        "(0, 0.5]": [2, 3],
        "(0.5, 1]": [4],
        "(1, inf]": [5],
    }
    for bad in ("0,x", "0,inf"):
        with pytest.raises(ValueError, match="--bins"):
            mod.parse_edges(bad)


def test_paired_times_compare_only_trials_every_method_completes():
    spec = importlib.util.spec_from_file_location("paired_times_check", EXPERIMENTS / "paired_times_check.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    steps = {"slide": np.array([10, 12, 5, 7]), "robust-ra": np.array([11, 12, 9, 3])}
    done = {"slide": np.array([True, True, True, True]), "robust-ra": np.array([True, True, True, False])}
    res = mod.paired_times(steps, done, dt=0.1)
    # by hand: trials 0-2 count; SLIDE 1.0 / 1.2 / 0.5 s, Robust-RA 1.1 / 1.2 / 0.9 s
    assert res["trials_all_complete"] == 3
    assert res["versus"]["robust-ra"]["faster"] == pytest.approx(2 / 3)
    assert res["versus"]["robust-ra"]["slower"] == 0.0
    assert res["versus"]["robust-ra"]["mean_difference_s"] == pytest.approx(-0.5 / 3)
    assert res["methods"]["robust-ra"]["behind_fastest_0.2s"] == pytest.approx(1 / 3)  # 0.9 s vs 0.5 s
    assert res["methods"]["slide"]["behind_fastest_0.2s"] == 0.0
    assert res["methods"]["slide"]["median"] == pytest.approx(1.0) and res["methods"]["robust-ra"][
        "max"
    ] == pytest.approx(1.2)
    # Robust-RA misses trial 3, which SLIDE completes in 0.7 s
    assert res["where_others_do_not_complete"]["robust-ra"] == {
        "trials": 1,
        "first_completes": 1,
        "first_mean_time_s": pytest.approx(0.7),
    }


def _load_script(name):
    spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_inference_hypothesis_counts_steps_outside_the_bound_by_hand():
    mod = _load_script("inference_hypothesis_check")
    lo, hi = torch.tensor([[-1.0, -1.0]] * 3), torch.tensor([[1.0, 1.0]] * 3)
    u = torch.tensor([[0.5, -0.5], [1.5, 0.0], [0.0, -1.0]])  # inside, outside on joint 1, on the edge
    assert mod.outside_bound(u, lo, hi).tolist() == [False, True, False]
    # 2 trials over 4 steps; trial 0 collides at step 3 (ends after step index 2), trial 1 runs on
    outside = np.array([[1, 0], [0, 0], [0, 1], [1, 1]], dtype=bool)
    active = np.array([[1, 1], [1, 1], [1, 1], [0, 1]], dtype=bool)
    r = mod.violation_summary(outside, active, collision=np.array([True, False]), end_step=np.array([3, 4]), window=2)
    # running steps 3 + 4 = 7, outside while running: (0, 0), (2, 1), (3, 1) -> 3; step 3 of trial 0 is after it ended
    assert r["steps_outside"] == pytest.approx(3 / 7) and r["trials_outside"] == 1.0
    # trial 0's last 2 steps before its end (indices 1, 2) hold no violation of its own: 0 of 1 collision
    assert r["collisions"] == 1 and r["collisions_after_outside"] == 0.0


def test_inference_hypothesis_robust_ra_box_is_never_left():
    # Robust-RA's box is the human's whole torque box, and the simulated human's torque is clipped to it
    r = _load_script("inference_hypothesis_check").main(["--methods", "robust-ra", "--trials", "16", "--seed", "3"])
    assert r["robust-ra"]["steps_outside"] == 0.0 and r["robust-ra"]["trials_outside"] == 0.0


def test_waiting_bounds_helpers_by_hand():
    mod = _load_script("waiting_bounds_check")
    box_lo, box_hi = torch.tensor([-10.0, -20.0]), torch.tensor([10.0, 20.0])
    lo, hi = torch.tensor([[-5.0, -20.0], [-10.0, -20.0]]), torch.tensor([[5.0, 0.0], [10.0, 20.0]])
    # by hand: row 0 (10/20 + 20/40) / 2 = 0.5; row 1 the whole box, 1
    assert mod.width_share(lo, hi, box_lo, box_hi).tolist() == [0.5, 1.0]
    rows = mod.outcome_rows(collision=np.array([True, False, False]), completion=np.array([False, True, False]))
    assert {k: v.nonzero()[0].tolist() for k, v in rows.items()} == {
        "completed": [1],
        "timed out": [2],
        "collided": [0],
    }
    values = np.array([[1.0, 2.0, 3.0], [5.0, 6.0, 7.0]])
    running = np.array([[True, True, True], [False, True, True]])
    # the timed-out trial (column 2) ran both steps: (3 + 7) / 2; the collided one only the first
    assert mod.per_outcome_means(values, running, rows["timed out"]) == 5.0
    assert mod.per_outcome_means(values, running, rows["collided"]) == 1.0
    assert np.isnan(mod.per_outcome_means(values, running, np.zeros(3, bool)))


def test_waiting_bounds_check_partitions_the_trials_and_its_bounds_lie_in_the_box():
    root = REPO / "paper_results/checkpoints/viscous"
    r = _load_script("waiting_bounds_check").main(
        [
            "--scene",
            "viscous",
            "--methods",
            "slide",
            "--trials",
            "6",
            "--seed",
            "3",
            "--policy-dir",
            f"slide={root / 'slide'}",
            "--policy-dir",
            f"marginal-ra={root / 'marginal-ra'}",
        ]
    )
    assert sum(v["trials"] for v in r["slide"].values()) == 6
    for v in r["slide"].values():
        if v["trials"]:
            assert 0.0 < v["slide width"] <= 1.0 and 0.0 < v["marginal-ra width"] <= 1.0 and 0.0 <= v["V > 0"] <= 1.0
            assert v["l"] > 0.0 and v["gap"] > 0.0 and v["speed"] >= 0.0  # running steps: not yet reached, no contact
    end = r["slide"]["timed out"]["at the end"]
    assert (r["slide"]["timed out"]["trials"] == 0) == np.isnan(end["robot_to_object"])


def test_end_of_episode_names_the_robots_nearest_object_by_hand():
    from slide.config import SceneConfig

    mod = _load_script("waiting_bounds_check")
    scene = Scene(SceneConfig())
    x = scene.sample_initial_states(3, torch.Generator().manual_seed(0)).numpy()
    robot_ee, hand = scene.end_effectors(torch.as_tensor(x))
    d_robot, d_hand = scene.object_distances(robot_ee), scene.object_distances(hand)
    nearest = d_robot.argmin(dim=1)
    goals = np.array([nearest[0].item(), (nearest[1].item() + 1) % 4, nearest[2].item()])  # 2 of 3 match
    e = mod.end_of_episode(scene, x, goals)
    assert e["object_is_humans_goal"] == pytest.approx(2 / 3)
    assert e["robot_to_object"] == pytest.approx(float(d_robot.min(dim=1).values.median()))
    assert e["hand_to_object"] == pytest.approx(float(d_hand[torch.arange(3), nearest].median()))


def test_waiting_bounds_check_refuses_a_non_belief_method():
    with pytest.raises(ValueError, match="unknown belief method"):
        _load_script("waiting_bounds_check").main(["--methods", "robust-ra", "--trials", "2"])


def test_torque_grid_spans_the_box_corners_included():
    mod = _load_script("sampled_actions_check")
    grid = mod.torque_grid(torch.tensor([-20.0, -10.0]), torch.tensor([20.0, 10.0]), 3)
    assert grid.shape == (9, 2)
    assert {tuple(u) for u in grid.tolist()} == {(a, b) for a in (-20.0, 0.0, 20.0) for b in (-10.0, 0.0, 10.0)}


def test_sampled_actions_check_runs_both_rollouts_on_the_same_trials():
    # the viscous archive: both rollouts partition the same trials; the critic part counts the
    # mean's timeouts and is nan when there are none
    root = REPO / "paper_results/checkpoints/viscous"
    r = _load_script("sampled_actions_check").main(
        [
            "--scene",
            "viscous",
            "--methods",
            "robust-ra",
            "--trials",
            "6",
            "--seed",
            "3",
            "--policy-dir",
            f"robust-ra={root / 'robust-ra'}",
            "--greedy",
        ]
    )["robust-ra"]
    for name in ("mean", "sampled", "critic-greedy"):
        s = r[name]
        assert s["collision_rate"] + s["completion_rate"] + s["timeout_rate"] == pytest.approx(1.0)
    c = r["critic at the mean's timeouts"]
    assert c["trials"] == round(6 * r["mean"]["timeout_rate"])
    assert (c["trials"] == 0) == np.isnan(c["q_range"])
    if c["trials"]:
        assert c["q_range"] >= 0.0


def _viscous_robust_ra_at_starts(n: int, seed: int):
    """The viscous archive's Robust-RA, its game, n start states, their observations and adversary replies."""
    from slide.config import viscous_drive_scene
    from slide.policy_io import load_policy

    root = REPO / "paper_results/checkpoints/viscous"
    scene = Scene(viscous_drive_scene())
    solver, game = load_policy("robust-ra", root / "robust-ra", scene.config)
    state = scene.sample_initial_states(n, torch.Generator().manual_seed(seed))
    obs = game.observe(state)
    return solver, game, state, obs, solver.adversary_policy(obs, *game.adversary_box(state))


def test_critic_greedy_torque_is_the_lowest_q_candidate_by_brute_force():
    mod = _load_script("sampled_actions_check")
    solver, game, state, obs, u_adv = _viscous_robust_ra_at_starts(4, 1)
    grid = mod.torque_grid(solver.robot_low, solver.robot_high, 3)
    got = mod.greedy_torque(solver, obs, u_adv, grid)
    actor = solver.robot_policy(obs)
    for b in range(4):  # one row at a time, every candidate
        cands = [*grid, actor[b]]
        q = [float(solver.value(obs[b : b + 1], u[None], u_adv[b : b + 1])) for u in cands]
        torch.testing.assert_close(got[b], cands[int(np.argmin(q))])
        assert (got[b] >= solver.robot_low).all() and (got[b] <= solver.robot_high).all()


def test_critic_spread_over_the_corner_grid_matches_the_corners_by_hand():
    mod = _load_script("sampled_actions_check")
    solver, game, state, obs, u_adv = _viscous_robust_ra_at_starts(5, 0)
    got = mod.critic_spread(solver, game, state, points=2)
    lo, hi = solver.robot_low.tolist(), solver.robot_high.tolist()
    corners = [(lo[0], lo[1]), (lo[0], hi[1]), (hi[0], lo[1]), (hi[0], hi[1])]
    q = torch.stack([solver.value(obs, torch.tensor([c] * 5), u_adv) for c in corners])
    assert got["q_range"] == pytest.approx(float((q.max(0).values - q.min(0).values).median()), abs=1e-6)
    q_actor = solver.value(obs, solver.robot_policy(obs), u_adv)
    assert got["actor_minus_best"] == pytest.approx(float((q_actor - q.min(0).values).median()), abs=1e-6)
    assert got["q_actor"] == pytest.approx(float(q_actor.median()), abs=1e-6)
    assert got["l"] == pytest.approx(float(game.target_margin(state).median()), abs=1e-6)


def test_imagined_collision_flags_are_counted_by_hand():
    mod = _load_script("imagined_collision_check")
    # 3 trials over 5 steps: trial 0 collides after step index 3 (end 4), trial 1 completes at end 2, trial 2 runs on
    flags = np.array([[0, 1, 0], [1, 0, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1]], dtype=bool)
    active = np.array([[1, 1, 1], [1, 1, 1], [1, 0, 1], [1, 0, 1], [0, 0, 1]], dtype=bool)
    r = mod.flag_summary(
        flags,
        active,
        collision=np.array([True, False, False]),
        completion=np.array([False, True, False]),
        end_step=np.array([4, 2, 5]),
        window=2,
    )
    # trial 0's last 2 steps (indices 2, 3) hold a flag at 3; its first flag is at 1, 3 steps before its end
    assert r["collisions"] == 1 and r["collisions_flagged_before"] == 1.0 and r["median_lead_steps"] == 3.0
    # trial 1 (completed) is flagged at step 0 while running; running steps 4 + 2 + 5 = 11, flagged 2 + 1 + 3 = 6
    assert r["completed_trials_flagged"] == 1.0 and r["running_steps_flagged"] == pytest.approx(6 / 11)


def test_imagined_collision_check_runs_on_the_shipped_policy():
    r = _load_script("imagined_collision_check").main(["--methods", "robust-ra", "--trials", "8", "--seed", "3"])
    assert 0.0 <= r["robust-ra"]["running_steps_flagged"] <= 1.0


def test_robot_snapshots_check_rows_match_the_export(tmp_path):
    # a quick --average-robot 2 run: one row per candidate and the average; the average's row is the
    # exported policy's own closed loop on the same trials; a run without snapshots is refused
    from dataclasses import replace as dc_replace

    from comparisons.evaluate import Trials, run_closed_loop
    from slide.deploy import policy_controller
    from slide.policy_io import load_policy
    from slide.presets import QUICK as QUICK_SOLVER
    from slide.train_policy import TrainRun, train_policy

    train_policy(
        TrainRun(
            "robust-ra",
            tmp_path / "run",
            tmp_path / "out",
            config=dc_replace(QUICK_SOLVER, average_robot=2),
            progress=False,
        )
    )
    mod = _load_script("robot_snapshots_check")
    r = mod.main(
        [
            "--methods",
            "robust-ra",
            "--trials",
            "6",
            "--seed",
            "3",
            "--average",
            "2",
            "--policy-dir",
            f"robust-ra={tmp_path / 'out'}",
            "--run-dir",
            f"robust-ra={tmp_path / 'run'}",
        ]
    )
    rows = r["robust-ra"]
    assert [row["born"] for row in rows] == [60, 80, 100, "mean of last 2"]
    scene = Scene()
    solver, game = load_policy("robust-ra", tmp_path / "out", scene.config)
    direct = run_closed_loop(
        scene, policy_controller(solver, game), "influenceable", Trials.sample(scene, 6, 3), progress=False
    ).summary(scene.config.dt)
    assert {k: rows[-1][k] for k in direct} == pytest.approx(direct, nan_ok=True)
    # a run trained without --average-robot saves an empty snapshot list: the same checkpoint with that list
    ckpt = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    assert [m["born"] for m in ckpt["robot_snapshots"]] == [60, 80]
    (tmp_path / "plain").mkdir()
    torch.save({**ckpt, "robot_snapshots": []}, tmp_path / "plain" / "checkpoint.pt")
    with pytest.raises(ValueError, match="no robot snapshots"):
        mod.snapshot_outcomes(
            "robust-ra",
            scene,
            Trials.sample(scene, 2, 0),
            "influenceable",
            str(tmp_path / "out"),
            str(tmp_path / "plain"),
        )


def test_headline_rules_by_hand(tmp_path):
    # two evaluation seeds per training seed, values chosen so each rule's outcome is known by hand
    mod = _load_script("headline_rules")

    def write(name, rows, seed=1):
        keys = ("collision_rate", "completion_rate", "timeout_rate", "completion_time_mean")
        path = tmp_path / name
        path.write_text(json.dumps({"seed": seed, "methods": {m: dict(zip(keys, v)) for m, v in rows.items()}}))
        return str(path)

    # seed 0: SLIDE 1.9 s against 2.1 and 2.0 (C: 0.1 below both, at the bar), completes as Robust-RA
    s0 = [
        write(
            "a.json",
            {
                "robust-ra": (0.00, 0.96, 0.04, 2.0),
                "marginal-ra": (0.0, 0.9, 0.1, 2.2),
                "slide": (0.020, 0.96, 0.02, 1.8),
            },
        ),
        write("b.json", {"robust-ra": (0.02, 0.94, 0.04, 2.2), "marginal-ra": (0.0, 0.9, 0.1, 1.8)}, seed=2),
        write("b-slide.json", {"slide": (0.008, 0.94, 0.05, 2.0)}, seed=2),
    ]  # methods evaluated apart
    # seed 1: Robust-RA completes 89.9% (A fails); a faster NoSafety makes B fail
    s1 = [
        write(
            "c.json",
            {
                "robust-ra": (0.0, 0.899, 0.1, 2.0),
                "marginal-ra": (0.0, 0.9, 0.1, 2.0),
                "slide": (0.0, 0.95, 0.05, 1.5),
                "nosafety": (0.1, 0.9, 0.0, 1.4),
            },
        )
    ]
    groups = mod.main(["--group", f"0={','.join(s0)}", "--group", f"1={s1[0]}"])
    assert groups["0"]["robust-ra"]["completion_time_mean"] == pytest.approx(2.1)
    assert groups["0"]["slide"]["collision_rate"] == pytest.approx(0.014)  # within 1.5 points of 0.01
    assert mod.check_rules(groups["0"]) == {"A": True, "B": True, "C": True}
    assert mod.check_rules(groups["1"]) == {"A": False, "B": False, "C": True}
    pooled = mod.pooled(groups)
    assert set(pooled) == {"robust-ra", "marginal-ra", "slide"}  # NoSafety is not in every group
    assert pooled["robust-ra"]["completion_rate"] == pytest.approx((0.95 + 0.899) / 2)
    assert mod.check_rules(pooled) == {"A": True, "B": True, "C": True}
    assert "| pooled |" in mod.table(groups) and "| pooled |" not in mod.table(groups, pool=False)
    with pytest.raises(ValueError, match="no results for slide"):
        mod.mean_results([write("d.json", {"robust-ra": (0, 1, 0, 1), "marginal-ra": (0, 1, 0, 1)})])
    with pytest.raises(ValueError, match="different seeds"):  # SLIDE on seed 2 only
        mod.mean_results(s0[:1] + [write("e.json", {"robust-ra": (0, 1, 0, 1), "marginal-ra": (0, 1, 0, 1)}, 2)])
    with pytest.raises(ValueError, match="in another file"):
        mod.mean_results(s0 + s0[2:])
    # --partial: a diagnostic that trained two of the methods; the rules that need the third are n/a
    part = write("f.json", {"marginal-ra": (0.0, 0.9, 0.1, 2.2), "slide": (0.0, 0.95, 0.05, 1.9)})
    with pytest.raises(ValueError, match="no results for robust-ra"):
        mod.main(["--group", f"3={part}"])
    groups = mod.main(["--partial", "--group", f"3={part}", "--group", f"4={part}"])
    assert mod.check_rules(groups["3"]) == {"A": None, "B": None, "C": None}
    assert mod.check_rules({"robust-ra": {"collision_rate": 0.0, "completion_rate": 0.95}}) == {
        "A": True,
        "B": None,
        "C": None,
    }
    row = [line for line in mod.table(groups).splitlines() if line.startswith("| pooled |")][0]
    assert "not run" in row and row.endswith("| n/a | n/a | n/a |") and "1.900 s" in row
