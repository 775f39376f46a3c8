"""`slide bench`'s step breakdown: its FLOP count against the closed form of an MLP, and its rows."""

import math

import torch

from comparisons.bench.step import bench_step_breakdown, matmul_rate, torch_flops
from slide.reach_avoid.networks import mlp


def test_flops_of_an_mlp_are_two_per_multiply_add_of_each_layer():
    b, d_in, h, d_out = 7, 5, 16, 3
    net = mlp(d_in, d_out, h, depth=2)
    x = torch.randn(b, d_in)
    assert torch_flops(lambda: net(x)) == 2 * b * (d_in * h + h * h + h * d_out)


def test_the_rate_is_a_finite_positive_flop_rate():
    r = matmul_rate(size=128, repeats=2)
    assert math.isfinite(r) and 1e7 < r < 1e13


def test_rows_name_each_part_and_its_floor():
    rows = dict(bench_step_breakdown(quick=True))  # the arm game only at quick size
    n = 128
    for part in ("game step", "dynamics (compiled step and queries)", "bookkeeping (game step less its parts)"):
        assert f"Robust-RA, {part}, {n} envs" in rows, part
    assert "floor" in rows[f"Robust-RA, dynamics (compiled step and queries), {n} envs"]
    assert "floor" in rows[f"Robust-RA, policies (robot and adversary, one sample each), {n} envs"]
    assert any(k.startswith("float32 matrix-product rate") for k in rows)
