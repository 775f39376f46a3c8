"""The humans' rules, pinned one by one."""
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
