"""Scene margins, observation and initial conditions."""

import math

import numpy as np
import pytest
import torch

from slide.config import SceneConfig
from slide.scene import OBS_DIM, Scene, check_state


def state(qr, qh):
    x = torch.zeros(1, 8, dtype=torch.float64)
    x[0, :2], x[0, 4:6] = torch.tensor(qr), torch.tensor(qh)
    return x


def test_failure_margin_positive_only_on_overlap(scene):
    # both arms stretched straight toward each other: overlap (bases 0.9 apart, reach 0.7 each)
    assert scene.failure_margin(state([math.pi / 2, 0.0], [math.pi / 2, 0.0])).item() > 0
    # both folded back to their own sides: far apart; g = -(gap between capsules)
    x = state([0.3, 2.5], [0.3, 2.5])
    r, h = scene.links(x)
    gap = min(np.linalg.norm(a - b) for a in r.reshape(-1, 2).numpy() for b in h.reshape(-1, 2).numpy())
    g = scene.failure_margin(x).item()
    assert g < 0 and -g <= gap - 0.08 + 1e-9


def test_target_margin_zero_at_radius():
    cfg = SceneConfig()
    scene = Scene(cfg)
    x = state([1.2, 0.7], [0.5, 0.5])
    ee = scene.robot.points(x[:, :4])[2][0].numpy()
    objects = (tuple(ee + [cfg.target_radius, 0.0]),) + cfg.objects[1:]
    moved = Scene(SceneConfig(objects=objects))
    assert abs(moved.target_margin(x).item()) < 1e-12


def test_observation_is_24d_robot_first(scene):
    x = scene.sample_initial_states(5, torch.Generator().manual_seed(0))
    obs = scene.observe(x)
    assert obs.shape == (5, OBS_DIM)
    np.testing.assert_allclose(obs[:, 8:10].numpy(), scene.end_effectors(x)[0].numpy())
    np.testing.assert_allclose(obs[:, 20:22].numpy(), scene.end_effectors(x)[1].numpy())


@pytest.mark.parametrize("oversample", [1, 8])
def test_initial_states_are_free_at_rest_and_seeded(scene, oversample):
    a = scene.sample_initial_states(300, torch.Generator().manual_seed(3), oversample)
    b = scene.sample_initial_states(300, torch.Generator().manual_seed(3), oversample)
    assert torch.equal(a, b)
    assert (a[:, [2, 3, 6, 7]] == 0).all()
    assert (scene.min_capsule_distance(a) > scene.config.init_clearance).all()
    assert (scene.target_margin(a) > 0).all()
    assert (scene.depth_into_table(a) <= scene.config.init_max_depth).all()


def test_oversampling_keeps_the_initial_state_distribution(scene):
    """Both draw from the same constrained uniform law: compare moments over many states."""
    a = scene.sample_initial_states(4000, torch.Generator().manual_seed(5), 1)[:, [0, 1, 4, 5]]
    b = scene.sample_initial_states(4000, torch.Generator().manual_seed(6), 8)[:, [0, 1, 4, 5]]
    se = (a.var(0) / 4000 + b.var(0) / 4000).sqrt()
    assert ((a.mean(0) - b.mean(0)).abs() < 4 * se).all(), (a.mean(0), b.mean(0))


def test_check_state_errors_name_the_problem():
    with pytest.raises(ValueError, match=r"shape \(B, 8\)"):
        check_state(np.zeros((3, 7)))
    bad = np.zeros((3, 8))
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"NaN.*rows \[1\]"):
        check_state(bad)


def test_fused_step_equals_separate_arm_steps(scene):
    """The fused step equals each arm stepped alone with its torque clipped to its own box;
    the draws reach past both boxes so the clipping is exercised too."""
    gen = torch.Generator().manual_seed(4)
    x = scene.sample_initial_states(16, gen)
    x[:, [2, 3, 6, 7]] = torch.randn(16, 4, dtype=torch.float64, generator=gen)
    u_r = torch.randn(16, 2, dtype=torch.float64, generator=gen) * 12
    u_h = torch.randn(16, 2, dtype=torch.float64, generator=gen) * 6
    c = scene.config
    box_r = [torch.as_tensor(b, dtype=torch.float64) for b in (c.robot.torque_low, c.robot.torque_high)]
    box_h = [torch.as_tensor(b, dtype=torch.float64) for b in (c.human.torque_low, c.human.torque_high)]
    assert ((u_r < box_r[0]) | (u_r > box_r[1]) | (u_h < box_h[0]) | (u_h > box_h[1])).any()
    sep = torch.cat(
        [
            scene.robot.step(x[:, :4], u_r.clamp(*box_r), c.dt, c.substeps),
            scene.human.step(x[:, 4:], u_h.clamp(*box_h), c.dt, c.substeps),
        ],
        1,
    )
    torch.testing.assert_close(scene.step(x, u_r, u_h), sep, atol=1e-12, rtol=0)
