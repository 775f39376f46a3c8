"""The humans' rules, pinned one by one."""

import numpy as np
import pytest
import torch

from slide.config import BOTTLE, MUG
from slide.humans import SimulatedHuman


def make(scene, kind, goal):
    return SimulatedHuman(scene, kind, torch.tensor([goal]), torch.Generator().manual_seed(0))


def set_belief(h, b):
    h.belief = torch.tensor([b], dtype=torch.float64)


def test_scene_classes_are_two_mugs_two_bottles(scene):
    assert sorted(scene.config.object_classes) == [MUG, MUG, BOTTLE, BOTTLE]


def same_class_other(scene, goal):
    cls = scene.object_classes
    return next(g for g in range(4) if g != goal and cls[g] == cls[goal])


def test_influenceable_switches_to_least_likely_when_confident_and_same_class(scene):
    goal = 0
    other = same_class_other(scene, goal)
    h = make(scene, "influenceable", goal)
    b = [0.2] * 4
    b[other], least = 0.4, next(g for g in range(4) if g not in (goal, other))
    b[least] = 0.0
    b = [v / sum(b) for v in b]
    set_belief(h, b)
    changed = h.choose_goal(torch.tensor([True]))
    assert changed.item() and h.goal.item() == least


def test_influenceable_keeps_goal_below_threshold_or_other_class(scene):
    goal = 0
    h = make(scene, "influenceable", goal)
    set_belief(h, [0.3, 0.25, 0.25, 0.2])  # likeliest is its own goal at exactly 0.3: not > 0.3
    assert not h.choose_goal(torch.tensor([True])).item()
    diff = next(g for g in range(4) if scene.object_classes[g] != scene.object_classes[goal])
    b = [0.1] * 4
    b[diff] = 0.7
    set_belief(h, b)
    assert not h.choose_goal(torch.tensor([True])).item() and h.goal.item() == goal


def test_stubborn_never_switches(scene):
    h = make(scene, "stubborn", 0)
    set_belief(h, [0.97, 0.01, 0.01, 0.01])
    assert not h.choose_goal(torch.tensor([True])).item() and h.goal.item() == 0


def test_adversarial_follows_belief_argmax(scene):
    h = make(scene, "adversarial", 0)
    for g in (2, 1, 3):
        b = [0.1] * 4
        b[g] = 0.7
        set_belief(h, b)
        h.choose_goal(torch.tensor([True]))
        assert h.goal.item() == g


def test_belief_is_bayes_on_action_likelihoods(scene):
    x = scene.sample_initial_states(3, torch.Generator().manual_seed(1))
    h = SimulatedHuman(scene, "stubborn", torch.zeros(3, dtype=torch.long), torch.Generator().manual_seed(0))
    u = torch.randn(3, 2, dtype=torch.float64) * 5
    prior = h.belief.clone()
    loglik = h.goal_likelihoods(x, u)
    h.observe(x, u)
    post = prior * torch.exp(loglik - loglik.max(1, keepdim=True).values)
    post = post / post.sum(1, keepdim=True)
    f = scene.config.human_model.belief_floor
    torch.testing.assert_close(h.belief, (1 - f) * post + f / 4)


def test_belief_concentrates_on_the_goal_the_robot_heads_to(scene):
    from safefilters.computed_torque import torch_computed_torque

    x = scene.sample_initial_states(64, torch.Generator().manual_seed(2))
    goal = torch.randint(4, (64,), generator=torch.Generator().manual_seed(3))
    h = SimulatedHuman(scene, "stubborn", torch.zeros(64, dtype=torch.long), torch.Generator().manual_seed(0))
    c = scene.config
    for _ in range(10):
        u = torch_computed_torque(c.robot, c.robot_gains, x[:, :4], scene.objects[goal])
        h.observe(x, u)
        x = scene.step(x, u, torch.zeros(64, 2, dtype=torch.float64))
    assert (h.belief.argmax(1) == goal).float().mean() > 0.9


def test_unknown_kind_is_a_clear_error(scene):
    with pytest.raises(ValueError, match="unknown human 'lazy'"):
        make(scene, "lazy", 0)


def test_capable_human_reaches_with_its_effort_while_its_arm_and_adversary_keep_the_whole_box():
    from safefilters.computed_torque import torch_computed_torque
    from slide.config import capable_human_scene
    from slide.games import ArmGame
    from slide.scene import Scene

    scene = Scene(capable_human_scene())
    c = scene.config
    n = 256
    x = scene.sample_initial_states(n, torch.Generator().manual_seed(3))
    goals = torch.randint(4, (n,), generator=torch.Generator().manual_seed(4))
    h = SimulatedHuman(scene, "influenceable", goals, torch.Generator().manual_seed(5))
    u = h.act(x)
    # reference: the PD law plus the same noise, clipped to ±10 by hand
    pd = torch_computed_torque(c.human, c.human_model.gains, x[:, 4:], scene.objects[goals])
    noise = (
        torch.randn(pd.shape, generator=torch.Generator().manual_seed(5), dtype=pd.dtype)
        * c.human_model.torque_noise_std
    )
    torch.testing.assert_close(u, (pd + noise).clamp(-10.0, 10.0))
    assert u.abs().max() <= 10.0 and (pd + noise).abs().max() > 10.0  # the limit acted
    # the arm itself still takes 18 N·m, and Robust-RA's adversary gets the whole box
    u_r = torch.zeros(1, 2, dtype=x.dtype)
    fast = scene.step(x[:1], u_r, torch.full((1, 2), 18.0, dtype=x.dtype))
    slow = scene.step(x[:1], u_r, torch.full((1, 2), 10.0, dtype=x.dtype))
    assert (fast[:, 6:8] - slow[:, 6:8]).abs().max() > 0.1  # 8 N·m more moves the arm measurably faster
    lo, hi = ArmGame(c).adversary_box(torch.zeros(2, 24))
    assert hi.tolist() == [[18.0, 18.0]] * 2 and lo.tolist() == [[-18.0, -18.0]] * 2


def test_a_bad_effort_limit_is_refused_by_name():
    from slide.config import HumanConfig

    for bad in [(0.0, 10.0), (float("nan"), 10.0), (10.0,)]:
        with pytest.raises(ValueError, match="effort_limit"):
            HumanConfig(effort_limit=bad)


def test_the_motion_reading_reads_a_robot_that_is_not_nosafety():
    """Against the straight-line reacher (a velocity law, not NoSafety's torques) the motion reading names
    the object the robot heads to far more often than the torque reading does, after 1 s."""
    from dataclasses import replace

    from comparisons.evaluate import Trials, run_closed_loop
    from slide.config import scene_config
    from slide.reachers import StraightLineReacher
    from slide.scene import Scene

    base = scene_config("contested-wide")
    share = {}
    for reading in ("motion", "torque"):
        scene = Scene(replace(base, human_model=replace(base.human_model, inference=reading)))
        trials = Trials.sample(scene, 40, 5)
        robot = StraightLineReacher(scene)
        out = run_closed_loop(scene, robot, "stubborn", trials, record=True, progress=False)
        k = np.minimum(10, out.end_step)
        likeliest = out.trajectory["human_belief"][np.arange(40), k].argmax(-1)
        share[reading] = float((likeliest == robot.goal.numpy()).mean())
    assert share["motion"] >= 0.9 and share["motion"] > share["torque"] + 0.2, share


def test_the_motion_reading_needs_the_state_after_the_action(scene):
    from dataclasses import replace

    from slide.scene import Scene

    s = Scene(replace(scene.config, human_model=replace(scene.config.human_model, inference="motion")))
    h = SimulatedHuman(s, "influenceable", torch.zeros(2, dtype=torch.long), torch.Generator().manual_seed(0))
    x = s.sample_initial_states(2, torch.Generator().manual_seed(1))
    with pytest.raises(ValueError, match="x_next"):
        h.observe(x, torch.zeros(2, 2))


def test_the_head_start_moves_only_the_human_toward_its_goal():
    from dataclasses import replace

    from slide.config import SceneConfig
    from slide.scene import Scene

    rest = Scene(SceneConfig())
    lead = Scene(replace(SceneConfig(), init_human_lead=(1.0, 1.0)))
    x0, g0 = rest.sample_starts(64, torch.Generator().manual_seed(3))
    x1, g1 = lead.sample_starts(64, torch.Generator().manual_seed(3))
    assert torch.equal(g0, g1)
    assert torch.all(x1[:, 2:4] == 0) and torch.all(x1[:, 6:8].abs().sum(1) > 0)  # robot at rest, human moving
    h0, h1 = rest.human.points(x0[:, 4:])[2], lead.human.points(x1[:, 4:])[2]
    d0, d1 = (h0 - rest.objects[g0]).norm(dim=1), (h1 - rest.objects[g1]).norm(dim=1)
    assert (d1 < d0).float().mean() > 0.8  # (rows redrawn for clearance start elsewhere)
    assert torch.all(lead.min_capsule_distance(x1) > lead.config.init_clearance)
