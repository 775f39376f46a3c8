"""The one arm definition: CasADi and torch agree, energy is conserved, kinematics match finite differences."""

import numpy as np
import pytest
import torch

from safefilters.arm import (
    ArmParams,
    CasadiArm,
    ee_jacobian,
    ee_jacobian_dot_qd,
    forward_dynamics,
    inverse_dynamics,
    kinematics,
)
from safefilters.arm_torch import TORCH_OPS, TorchArm
from slide.config import SceneConfig

PARAMS = [
    ArmParams(),
    ArmParams(
        base=(0.1, 0.9), base_angle=np.pi, link_lengths=(0.3, 0.45), link_masses=(3.0, 1.5), torque_limit=(10.0, 10.0)
    ),
    ArmParams(max_joint_speed=(0.75, 2.0)),
    ArmParams(link_masses=(20.0, 20.0), joint_friction=(20.0, 10.0)),
]


def random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-np.pi, np.pi, (n, 2)), rng.normal(0, 3, (n, 2))], 1)
    u = rng.uniform(-20, 20, (n, 2))
    return x, u


def test_casadi_and_torch_dynamics_agree():
    for p in PARAMS:
        x, u = random_states(200)
        ca_arm, t_arm = CasadiArm(p), TorchArm(p)
        xdot_ca = np.asarray(ca_arm.derivative.map(200)(x.T, u.T)).T
        xdot_t = t_arm.derivative(torch.from_numpy(x), torch.from_numpy(u)).numpy()
        np.testing.assert_allclose(xdot_t, xdot_ca, rtol=0, atol=1e-9)
        step_ca = np.asarray(ca_arm.rk4_step(0.1, 5).map(200)(x.T, u.T)).T
        step_t = t_arm.step(torch.from_numpy(x), torch.from_numpy(u), 0.1, 5).numpy()
        np.testing.assert_allclose(step_t, step_ca, rtol=0, atol=1e-9)


def test_inverse_dynamics_inverts_forward_dynamics():
    for p in (PARAMS[1], PARAMS[3]):
        x, u = (torch.from_numpy(a) for a in random_states(100, 1))
        qdd = forward_dynamics(p, *x[:, 1:].unbind(-1), *u.unbind(-1), TORCH_OPS)
        u_back = inverse_dynamics(p, x[:, 1], x[:, 2], x[:, 3], *qdd, TORCH_OPS)
        np.testing.assert_allclose(torch.stack(u_back, -1).numpy(), u.numpy(), atol=1e-10)


def test_viscous_friction_dissipates_power_b_qd_squared():
    # power balance of a rigid body with viscous joints: dE/dt = u·q̇ − Σ b_i q̇_i²
    p = PARAMS[3]
    arm = TorchArm(p)
    x, u = (torch.from_numpy(a) for a in random_states(64, 4))
    h = 1e-5
    de_dt = (arm.energy(arm.step(x, u, h, 1)) - arm.energy(arm.step(x, u, -h, 1))) / (2 * h)
    b = torch.tensor(p.joint_friction, dtype=torch.float64)
    expected = (u * x[:, 2:]).sum(-1) - (b * x[:, 2:] ** 2).sum(-1)
    np.testing.assert_allclose(de_dt.numpy(), expected.numpy(), rtol=1e-5, atol=1e-5)


def test_zero_torque_conserves_energy_over_10_s():
    # the speed limit and friction remove energy
    for p in [p for p in PARAMS if p.max_joint_speed is None and not any(p.joint_friction)]:
        arm = TorchArm(p)
        x0 = torch.from_numpy(random_states(50, 2)[0])
        x, e0 = x0, arm.energy(x0)
        for _ in range(100):  # 100 control periods of 0.1 s at the scene's substeps
            x = arm.step(x, torch.zeros(50, 2, dtype=torch.float64), 0.1, SceneConfig().substeps)
        rel = ((arm.energy(x) - e0).abs() / e0).max().item()
        assert rel < 1e-3, rel


def test_jacobians_match_finite_differences():
    p = PARAMS[1]
    x = torch.from_numpy(random_states(20, 3)[0])
    q1, q2, qd1, qd2 = x.unbind(-1)
    h = 1e-6
    j = torch.stack(
        [torch.stack(r, -1) for r in (ee_jacobian(p, q1, q2, TORCH_OPS)[:2], ee_jacobian(p, q1, q2, TORCH_OPS)[2:])], 1
    )
    for k, (dq1, dq2) in enumerate(((h, 0), (0, h))):
        plus = kinematics(p, q1 + dq1, q2 + dq2, TORCH_OPS)[2:]
        minus = kinematics(p, q1 - dq1, q2 - dq2, TORCH_OPS)[2:]
        fd = torch.stack([(a - b) / (2 * h) for a, b in zip(plus, minus)], -1)
        np.testing.assert_allclose(j[:, :, k].numpy(), fd.numpy(), atol=1e-8)

    # J̇ q̇ = d/dt (J q̇) at fixed q̇, along q(t) = q + t q̇
    def jq(t):
        j = ee_jacobian(p, q1 + t * qd1, q2 + t * qd2, TORCH_OPS)
        return torch.stack([j[0] * qd1 + j[1] * qd2, j[2] * qd1 + j[3] * qd2], -1)

    fd = (jq(h) - jq(-h)) / (2 * h)
    np.testing.assert_allclose(
        torch.stack(ee_jacobian_dot_qd(p, q1, q2, qd1, qd2, TORCH_OPS), -1).numpy(), fd.numpy(), atol=1e-6
    )
    # the symbolic CasADi Jacobian agrees with the analytic one
    ca_j = CasadiArm(p).ee_jacobian
    for i in range(5):
        np.testing.assert_allclose(np.asarray(ca_j(x[i].numpy())), j[i].numpy(), atol=1e-12)


def test_observation_layout():
    arm = TorchArm(PARAMS[0])
    x = torch.from_numpy(random_states(7, 4)[0])
    obs = arm.observation(x)
    assert obs.shape == (7, 12)
    np.testing.assert_allclose(obs[:, 0].numpy(), np.cos(x[:, 0].numpy()))
    np.testing.assert_allclose(obs[:, 3].numpy(), np.sin(x[:, 1].numpy()))
    np.testing.assert_allclose(obs[:, 8:10].numpy(), arm.points(x)[2].numpy())


def test_speed_limit_clips_each_substep_and_leaves_slow_motion_alone():
    """Closed form: a substep well below the limit is plain RK4; one that starts at the limit ends
    exactly at ±ω, having moved each joint by at most ω·h."""
    p, free = ArmParams(max_joint_speed=(0.75, 0.75)), ArmParams()
    x = torch.tensor([[0.3, 0.5, 0.1, -0.2], [0.3, 0.5, 0.75, -0.75]], dtype=torch.float64)
    u = torch.tensor([[1.0, -1.0], [20.0, -20.0]], dtype=torch.float64)
    h = 0.0125
    limited, plain = TorchArm(p).step(x, u, h), TorchArm(free).step(x, u, h)
    torch.testing.assert_close(limited[0], plain[0], rtol=0, atol=0)
    assert plain[1, 2] > 0.75 and plain[1, 3] < -0.75
    torch.testing.assert_close(limited[1, 2:], torch.tensor([0.75, -0.75], dtype=torch.float64), rtol=0, atol=0)
    moved = (limited[1, :2] - x[1, :2]).abs()
    assert torch.all(moved <= 0.75 * h + 1e-15) and torch.all(moved > 0.7 * h)


def test_speed_limited_arm_cannot_be_driven_past_its_no_load_speed():
    p = ArmParams(max_joint_speed=(0.75, 0.75))
    arm = TorchArm(p)
    x = torch.zeros(64, 4, dtype=torch.float64)
    x[:, :2] = torch.rand(64, 2, generator=torch.Generator().manual_seed(0)) * 6 - 3
    u = torch.tensor([[20.0, -20.0]], dtype=torch.float64).expand(64, 2)
    for _ in range(30):  # 3 s of full torque
        x = arm.step(x, u, 0.1, 8)
    assert x[:, 2:].abs().max() <= 0.75 + 1e-12, x[:, 2:].abs().max()
    assert x[:, 2].max() > 0.6  # and they do get close to it


def test_fused_scene_step_keeps_each_arm_its_own_motor():
    from slide.scene import Scene

    scene = Scene(SceneConfig())
    x = scene.sample_initial_states(16, torch.Generator().manual_seed(1))
    x[:, [2, 3, 6, 7]] = torch.randn(16, 4, dtype=torch.float64)
    u_r = torch.full((16, 2), 20.0, dtype=torch.float64)
    u_h = torch.full((16, 2), -10.0, dtype=torch.float64)
    fused = scene.step(x, u_r, u_h)
    c = scene.config
    separate = torch.cat(
        [scene.robot.step(x[:, :4], u_r, c.dt, c.substeps), scene.human.step(x[:, 4:], u_h, c.dt, c.substeps)], -1
    )
    torch.testing.assert_close(fused, separate, rtol=0, atol=1e-12)


def test_viscous_drive_scene_dissipates_and_stays_stable_at_its_substeps():
    # with zero torque a viscous arm only loses energy, every control period, and RK4 at the
    # scene's substeps must not blow up on its stiffest (most folded) configurations
    from slide.config import viscous_drive_scene

    c = viscous_drive_scene()
    assert all(b > 0 for b in c.robot.joint_friction + c.human.joint_friction)
    for p in (c.robot, c.human):
        arm = TorchArm(p)
        x = torch.from_numpy(random_states(200, 5)[0])
        e = arm.energy(x)
        for _ in range(20):
            x = arm.step(x, torch.zeros(200, 2, dtype=torch.float64), c.dt, c.substeps)
            e_next = arm.energy(x)
            assert torch.isfinite(x).all() and (e_next <= e + 1e-9).all()
            e = e_next
        assert (e < 0.1 * arm.energy(torch.from_numpy(random_states(200, 5)[0]))).all()  # 2 s of friction


def test_fast_robot_scene_gives_the_robot_twice_the_humans_top_speed():
    # a held shoulder torque τ on a viscous drive settles where friction takes it all, q̇ = τ / b:
    # 20 / 10 = 2 rad/s for the robot, 10 / 10 = 1 rad/s for the human (paper Sec. V: the robot
    # has the larger control authority), same torque boxes as the other scenes
    from slide.config import fast_robot_scene, viscous_drive_scene

    c = fast_robot_scene()
    assert c.robot.torque_limit == viscous_drive_scene().robot.torque_limit
    for p in (c.robot, c.human):
        arm, x = TorchArm(p), torch.tensor([[0.0, 1.0, 0.0, 0.0]], dtype=torch.float64)
        u = torch.tensor([[p.torque_limit[0], 0.0]], dtype=torch.float64)
        for _ in range(60):
            x = arm.step(x, u, c.dt, c.substeps)
        assert (
            abs(x[0, 2].item() - p.torque_limit[0] / p.joint_friction[0])
            < 0.03 * p.torque_limit[0] / p.joint_friction[0]
        )


def test_named_scenes_differ_only_in_the_arms_and_the_humans_effort():
    from dataclasses import replace

    from slide.config import SCENES, SceneConfig, capable_human_scene, fast_robot_scene, scene_config

    d = SceneConfig()
    assert fast_robot_scene() == d == scene_config("fast-robot")
    assert scene_config("viscous").robot.joint_friction == (20.0, 20.0)  # 20 N·m / 1 rad/s
    for name in SCENES:  # the table, objects, timing and the humans' rules are shared by every scene
        if name.startswith("contested"):
            continue  # the contested scenes change the start, the reading and the geometry: below
        c = scene_config(name)
        assert replace(c, robot=d.robot, human=d.human, human_model=replace(c.human_model, effort_limit=None)) == d
    for name in ("contested", "contested-18", "contested-short-lead", "contested-wide", "contested-wide-near"):
        c = scene_config(name)  # a capable human with a head start who reads the robot's motion
        assert c.robot == d.robot and c.human_model.inference == "motion" and c.init_human_lead[1] > 0
        assert c.human_model.effort_limit == d.human.torque_limit and c.human.torque_limit[0] > 10.0
        assert (
            replace(
                c,
                robot=d.robot,
                human=replace(c.human, torque_limit=d.human.torque_limit, base=d.human.base),
                human_model=d.human_model,
                init_human_lead=d.init_human_lead,
                objects=d.objects,
            )
            == d
        )
    assert scene_config("contested-wide").objects == tuple((x, 0.45) for x in (-0.45, -0.15, 0.15, 0.45))
    assert scene_config("contested-wide-near").human.base == (0.0, 0.8)
    capable = scene_config("capable-human")  # only the human's box and its chosen effort differ
    assert capable.robot == d.robot and capable.human.torque_limit == (18.0, 18.0)
    assert capable.human_model.effort_limit == d.human.torque_limit
    capable14 = scene_config("capable-human-14")
    assert replace(capable14, human=capable.human) == capable and capable14.human.torque_limit == (14.0, 14.0)
    with pytest.raises(ValueError, match="human_box"):
        capable_human_scene(human_box=8.0)  # a box below the person's own effort
    far = scene_config("far-human")  # the viscous drives, the human's base moved back
    assert far.robot == scene_config("viscous").robot and far.human.base == (0.0, 1.05)
    with pytest.raises(ValueError, match="robot_speed"):
        fast_robot_scene(robot_speed=0.0)
