"""The direction-bound gate's pieces against independent references: a grid search over z, the linear
box they encode, the true scene step, and a brute-force search over the torque box."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from direction_bound_gate import HeldTube, TubeConfig, linearised_next_ee, tube_rows, tube_scores

from slide.config import scene_config
from slide.scene import Scene


def test_tube_scores_match_a_grid_search_over_z():
    g = torch.Generator().manual_seed(3)
    p, m, h = 40, 3, 4
    logits = torch.randn(p, m, generator=g) * 2
    mean = torch.randn(p, m, h, 2, generator=g, dtype=torch.float64)
    std = torch.rand(p, m, h, 2, generator=g, dtype=torch.float64) + 0.1
    pos = mean[:, 0] + torch.randn(p, h, 2, generator=g, dtype=torch.float64) * 0.7
    eps = 0.2
    s = tube_scores(logits, mean, std, pos, eps)
    w = torch.softmax(logits, -1)
    grid = torch.arange(0, float(s.max()) + 1, 1e-3, dtype=torch.float64)  # past every score
    for i in range(p):
        keep = [j for j in range(m) if w[i, j] >= eps or j == int(w[i].argmax())]
        inside = torch.zeros_like(grid, dtype=torch.bool)
        for j in keep:  # mode j's tube holds every step and coordinate at z
            inside |= ((pos[i] - mean[i, j]).abs()[None] <= grid[:, None, None] * std[i, j][None]).flatten(1).all(1)
        assert abs(float(grid[inside.nonzero()[0, 0]]) - float(s[i])) <= 1.1e-3


def test_tube_rows_are_the_linear_box():
    g = torch.Generator().manual_seed(4)
    b = 64
    jac = torch.randn(b, 2, 2, generator=g, dtype=torch.float64)
    e0, u0 = torch.randn(b, 2, generator=g, dtype=torch.float64), torch.randn(b, 2, generator=g, dtype=torch.float64)
    lo = torch.randn(b, 2, generator=g, dtype=torch.float64)
    hi = lo + torch.rand(b, 2, generator=g, dtype=torch.float64) * 3
    gr, hr = tube_rows(jac, e0, u0, lo, hi)
    for _ in range(20):
        u = torch.randn(b, 2, generator=g, dtype=torch.float64) * 3
        e = e0 + (jac @ (u - u0)[..., None])[..., 0]
        want = ((e >= lo) & (e <= hi)).all(-1).numpy()
        got = (np.einsum("bpk,bk->bp", gr, u.numpy()) <= hr + 1e-12).all(-1)
        assert (want == got).all()


def _states(scene: Scene, n: int, seed: int) -> torch.Tensor:
    return scene.sample_initial_states(n, torch.Generator().manual_seed(seed)).double()


def test_linearised_next_ee_predicts_the_step():
    scene = Scene(scene_config("contested-wide-near"))
    x = _states(scene, 16, 1)
    x[:, 6:] = 0.5  # the human moving
    u_r = torch.zeros(16, 2, dtype=torch.float64)
    u = torch.rand(16, 2, generator=torch.Generator().manual_seed(2), dtype=torch.float64) * 16 - 8
    e0, jac = linearised_next_ee(scene, x, u_r, u, 1e-3)
    du = torch.tensor([[0.3, -0.2]], dtype=torch.float64).expand(16, 2)
    e1 = scene.end_effectors(scene.step(x, u_r, u + du))[1]
    lin = (jac @ du[..., None])[..., 0]
    assert (lin.norm(dim=-1) > 1e-5).all()  # the torque moves the end effector within one step
    assert ((e1 - e0 - lin).norm(dim=-1) <= 1e-2 * lin.norm(dim=-1)).all()


def _tube_at(scene: Scene, x, u_r, centre_torque, half_width: float, z: float = 1.0) -> HeldTube:
    """A held tube whose mode 0 is a box of `half_width` around where `centre_torque` takes the end
    effector next, mode 1 a box far away (never reachable), both alive."""
    game = SimpleNamespace(scene=scene, predictor=SimpleNamespace(config=SimpleNamespace(pred_steps=10)))
    tube = HeldTube(game, z)
    target = scene.end_effectors(scene.step(x, u_r, centre_torque))[1]
    b = x.shape[0]
    mean = torch.zeros(b, 2, 10, 2, dtype=torch.float64)
    mean[:, 0, 0], mean[:, 1, 0] = target, target + 5.0
    tube.mean, tube.std = mean, torch.full_like(mean, half_width / z)
    tube.alive = torch.ones(b, 2, dtype=torch.bool)
    return tube


def test_projection_is_the_nearest_torque_whose_next_end_effector_is_in_the_tube():
    scene = Scene(scene_config("contested-wide-near"))
    b = 3
    x = _states(scene, b, 5)
    u_r = torch.zeros(b, 2, dtype=torch.float64)
    gen = torch.Generator().manual_seed(6)
    centre = torch.rand(b, 2, generator=gen, dtype=torch.float64) * 16 - 8
    u_int = torch.rand(b, 2, generator=gen, dtype=torch.float64) * 28 - 14
    tube = _tube_at(scene, x, u_r, centre, half_width=2e-4)
    u = tube._project(x, u_r, u_int, 0, torch.ones(b, dtype=torch.bool))
    assert (u.abs() <= 14.0 + 1e-9).all()
    ee = scene.end_effectors(scene.step(x, u_r, u))[1]
    lo, hi = tube._boxes(0)
    assert ((ee >= lo[:, 0] - 1e-6) & (ee <= hi[:, 0] + 1e-6)).all()
    # brute force: every torque of a 121 x 121 grid over the box, the true step
    axis = torch.linspace(-14, 14, 121, dtype=torch.float64)
    grid = torch.cartesian_prod(axis, axis)
    for i in range(b):
        xi, ri = x[i : i + 1].expand(len(grid), 8), u_r[i : i + 1].expand(len(grid), 2)
        e = scene.end_effectors(scene.step(xi, ri, grid))[1]
        ok = ((e >= lo[i, 0]) & (e <= hi[i, 0])).all(-1)
        assert ok.any()
        best = (grid[ok] - u_int[i]).norm(dim=-1).min()
        # the projection is no farther from the intent than any admissible grid torque, nor closer than a cell
        assert float((u[i] - u_int[i]).norm()) <= float(best) + 1e-6
        assert float((u[i] - u_int[i]).norm()) >= float(best) - 28 / 120 * 2**0.5


def test_a_torque_already_inside_the_tube_is_kept():
    scene = Scene(scene_config("contested-wide-near"))
    x = _states(scene, 4, 7)
    u_r = torch.zeros(4, 2, dtype=torch.float64)
    u_int = torch.tensor([[3.0, -2.0], [0.0, 0.0], [-9.0, 4.0], [13.0, 13.0]], dtype=torch.float64)
    tube = _tube_at(scene, x, u_r, u_int, half_width=1e-3)
    u = tube._project(x, u_r, u_int, 0, torch.ones(4, dtype=torch.bool))
    assert torch.allclose(u, u_int, atol=1e-9)


@pytest.mark.parametrize("field,value", [("alpha", 0.0), ("delta", 1.0), ("epsilon", -0.1), ("newton_iters", 0)])
def test_config_refuses_bad_values_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        TubeConfig(**{field: value})


def test_a_mode_is_dropped_once_the_hand_leaves_its_tube_and_one_is_always_kept():
    scene = Scene(scene_config("contested-wide-near"))
    x = _states(scene, 3, 8)
    u_r = torch.zeros(3, 2, dtype=torch.float64)
    tube = _tube_at(scene, x, u_r, torch.zeros(3, 2, dtype=torch.float64), half_width=1e-2)
    centre = tube.mean[:, 0, 0].clone()
    # row 0 inside mode 0's box, row 1 inside mode 1's (5 m away), row 2 in neither (nearer mode 0's)
    ee = torch.stack([centre[0] + 0.005, centre[1] + 5.0, centre[2] + 0.5])
    tube._drop_left_modes(ee, 0)
    assert tube.alive.tolist() == [[True, False], [False, True], [True, False]]


def test_coverage_counts_the_paths_inside_a_kept_modes_tube():
    from direction_bound_gate import coverage

    class Fixed:  # a predictor whose mixture is known: mode 0 (weight ~1) at the origin, std 0.01 m
        def predict(self, features):
            p = features.shape[0]
            mean = torch.zeros(p, 2, 10, 4)
            std = torch.full((p, 2, 10, 4), 0.01)
            return SimpleNamespace(logits=torch.tensor([[9.0, 0.0]]).expand(p, 2), positions=mean[..., :2], std=std)

        def current_human_ee(self, features):
            return torch.zeros(features.shape[0], 2)

    off = torch.tensor([0.0, 0.015, 0.019, 0.03])  # the path's offset from the tube's centre line (m)
    targets = torch.zeros(4, 10, 4)
    targets[:, 5, 0] = off  # one step off by `off` in x
    cov = coverage(Fixed(), {"features": torch.zeros(4, 3), "targets": targets}, z=2.0, epsilon=0.05)
    assert cov["points"] == 4 and cov["coverage"] == 0.75  # inside at z = 2 iff |off| <= 0.02
    assert cov["half_width_m"] == pytest.approx([0.02, 0.02])
