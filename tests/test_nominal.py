"""The computed-torque law: CasADi and torch agree, it realises the commanded end-effector acceleration,
and NoSafety reaches an object when alone."""

import numpy as np
import pytest
import torch

from safefilters.arm import ArmParams, ee_jacobian, ee_jacobian_dot_qd, forward_dynamics, kinematics
from safefilters.arm_torch import TORCH_OPS
from safefilters.computed_torque import CasadiComputedTorque, PDGains, computed_torque_law, torch_computed_torque
from slide.nominal import NominalController, closest_object, nominal_plan


def random_batch(n, seed):
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform([0.2, -2.5], [2.9, 2.5], (n, 2)), rng.normal(0, 1, (n, 2))], 1)
    return x, rng.uniform([-0.4, 0.2], [0.4, 0.7], (n, 2))


def test_casadi_and_torch_laws_agree():
    p, g = ArmParams(), PDGains()
    x, target = random_batch(500, 0)
    u_ca = CasadiComputedTorque(p, g)(x, target)
    u_t = torch_computed_torque(p, g, torch.from_numpy(x), torch.from_numpy(target)).numpy()
    np.testing.assert_allclose(u_ca, u_t, atol=1e-9)
    assert np.all(np.abs(u_ca) <= 20.0)


def test_law_realises_the_end_effector_pd_acceleration():
    """Without damping and clipping: p̈ = Kp (p* − p) − Kd ṗ exactly (through the forward dynamics)."""
    p, g = ArmParams(), PDGains(kp=5.0, kd=3.0, damping=0.0, joint_damping=0.0)
    x, target = (torch.from_numpy(a) for a in random_batch(100, 1))
    q1, q2, qd1, qd2 = x.unbind(-1)
    u = computed_torque_law(p, g, q1, q2, qd1, qd2, (target[:, 0], target[:, 1]), TORCH_OPS)
    qdd1, qdd2 = forward_dynamics(p, q2, qd1, qd2, *u, TORCH_OPS)
    j11, j12, j21, j22 = ee_jacobian(p, q1, q2, TORCH_OPS)
    b = ee_jacobian_dot_qd(p, q1, q2, qd1, qd2, TORCH_OPS)
    acc = torch.stack([j11 * qdd1 + j12 * qdd2 + b[0], j21 * qdd1 + j22 * qdd2 + b[1]], -1)
    pos = torch.stack(kinematics(p, q1, q2, TORCH_OPS)[2:], -1)
    vel = torch.stack([j11 * qd1 + j12 * qd2, j21 * qd1 + j22 * qd2], -1)
    torch.testing.assert_close(acc, g.kp * (target - pos) - g.kd * vel, atol=1e-8, rtol=1e-8)


def test_nosafety_reaches_the_closest_object_alone(scene):
    x = scene.sample_initial_states(100, torch.Generator().manual_seed(0))
    goal = closest_object(scene, x)
    ctrl = NominalController(scene)
    for _ in range(60):
        x = scene.step(x, torch.from_numpy(ctrl(x.numpy())), torch.zeros(100, 2, dtype=torch.float64))
    _, _, ee = scene.robot.points(x[:, :4])
    d = (ee - scene.objects[goal]).norm(dim=-1)
    assert (d < scene.config.target_radius).float().mean() > 0.95


def test_plan_follows_the_same_law_as_nosafety(scene):
    x = scene.sample_initial_states(20, torch.Generator().manual_seed(1))
    plan = nominal_plan(scene, x, 5)
    ctrl, xr = NominalController(scene), x.clone()
    for k in range(5):
        xr = scene.step(xr, torch.from_numpy(ctrl(xr.numpy())), torch.zeros(20, 2, dtype=torch.float64))
        # same goal throughout (closest at the start) unless the closest object changes on the way
        same = closest_object(scene, xr) == closest_object(scene, x)
        np.testing.assert_allclose(plan[same, k].numpy(), scene.robot.points(xr[:, :4])[2][same].numpy(), atol=1e-9)


def test_an_auto_plan_compiles_at_its_first_large_batch_with_the_same_numbers_bitwise(scene):
    from slide.nominal import AUTO_JIT_ROWS, NominalPlan

    x = scene.sample_initial_states(AUTO_JIT_ROWS, torch.Generator().manual_seed(1))
    vm, auto = NominalPlan(scene, 3, 2), NominalPlan(scene, 3, 2, jit="auto")
    small = auto(x[:5])
    assert not auto.compiled and torch.equal(small, vm(x[:5]))
    large = auto(x)
    assert auto.compiled and not vm.compiled and torch.equal(large, vm(x))
    assert torch.equal(auto(x[:5]), small)  # compiled from now on, the same numbers
    with pytest.raises(ValueError, match="jit must be True, False or 'auto'"):
        NominalPlan(scene, 3, 2, jit="yes")
