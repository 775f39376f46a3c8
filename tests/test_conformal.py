"""Split-conformal calibration of the control bound (slide.conformal), against known answers."""

import math

import pytest
import torch
from scipy.stats import norm

from slide.conformal import (
    bisection_scores,
    calibrated_copy,
    conformal_quantile,
    conformal_rank,
    conformity_scores,
    torque_mixture,
)
from slide.predictors import BehaviorPredictor, PredictorConfig


def gaussian_scores(shape, gen):
    """One mode, one step, one joint, mean 0, std 1: the score of y is exactly |y|."""
    y = torch.randn(*shape, 1, 1, generator=gen, dtype=torch.float64)
    n = y.shape[0]
    logits = torch.zeros(n, 1, dtype=torch.float64)
    mean = torch.zeros(n, 1, 1, 1, dtype=torch.float64)
    return conformity_scores(logits, mean, torch.ones_like(mean), y, 0.05), y


def test_score_of_a_standard_gaussian_is_its_absolute_value():
    s, y = gaussian_scores((1000,), torch.Generator().manual_seed(0))
    assert torch.allclose(s, y.abs().flatten())


@pytest.mark.parametrize("alpha", [0.05, 0.1, 0.2])
def test_calibrated_z_approaches_the_known_quantile(alpha):
    s, _ = gaussian_scores((40_000,), torch.Generator().manual_seed(1))
    assert conformal_quantile(s, alpha) == pytest.approx(norm.ppf(1 - alpha / 2), abs=0.03)


@pytest.mark.parametrize("alpha", [0.05, 0.1, 0.2])
def test_held_out_coverage_is_at_least_one_minus_alpha_over_repeats(alpha):
    """n = 100 calibration scores per repeat, 3000 repeats; a repeat's held-out coverage of |y| <= z*
    is exactly 2 Phi(z*) - 1, on average ceil(101 (1 - alpha)) / 101 >= 1 - alpha in theory (the
    simulated mean within 3 standard errors, ~0.002). With delta = 0.1 (training-conditional) at
    most ~10% of the repeats fall short of 1 - alpha."""
    gen = torch.Generator().manual_seed(2)
    scores = [gaussian_scores((100,), gen)[0] for _ in range(3000)]
    coverage = 2 * norm.cdf([conformal_quantile(s, alpha) for s in scores]) - 1
    expected = math.ceil(101 * (1 - alpha)) / 101
    assert expected >= 1 - alpha
    assert coverage.mean() == pytest.approx(expected, abs=0.002)
    pac = 2 * norm.cdf([conformal_quantile(s, alpha, delta=0.1) for s in scores]) - 1
    assert (pac < 1 - alpha).mean() <= 0.1 + 0.02
    assert (coverage < 1 - alpha).mean() > (pac < 1 - alpha).mean()


def test_quantile_rank_and_edge_cases():
    s = torch.arange(1.0, 11.0)  # 1..10
    assert conformal_quantile(s, 0.2) == 9.0  # ceil(11 * 0.8) = 9th smallest
    assert conformal_quantile(s, 0.05) == math.inf  # rank 11 > n: only the whole box is guaranteed
    # training-conditional rank: Beta(k, n + 1 - k) below 1 - alpha with probability <= delta
    assert conformal_rank(10, 0.2, 0.5) == 9 and conformal_rank(10, 0.2, 0.1) == 11
    with pytest.raises(ValueError, match="delta"):
        conformal_rank(10, 0.2, 1.5)
    for bad in (0.0, 1.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="alpha"):
            conformal_quantile(s, bad)
    with pytest.raises(ValueError, match="finite"):
        conformal_quantile(torch.tensor([1.0, float("nan")]), 0.1)


@pytest.fixture(scope="module")
def random_predictor():
    torch.manual_seed(0)
    model = BehaviorPredictor(PredictorConfig(kind="marginal")).eval()
    with torch.no_grad():  # spread the outputs so that several modes pass the weight threshold
        model.y_std.fill_(3.0)
    return model


def test_closed_form_scores_match_bisection_on_the_deployed_bound(random_predictor):
    m = random_predictor
    gen = torch.Generator().manual_seed(3)
    feats = torch.randn(64, m.config.input_dim, generator=gen)
    torques = (torch.rand(64, m.config.pred_steps, 2, generator=gen) * 2 - 1) * 10
    low, high = torch.full((2,), -10.0), torch.full((2,), 10.0)
    logits, mean, std = torque_mixture(m, feats)
    closed = conformity_scores(logits, mean, std, torques, 0.05).double()
    bis = bisection_scores(m, feats, torques, low, high, 0.05)
    assert torch.allclose(closed, bis, atol=1e-3)
    # and the bound at each score contains all of that point's torques
    for i in range(0, 64, 8):
        lo, hi = m.bound(feats[i : i + 1], low, high, z=float(closed[i]) + 1e-4)
        assert (lo <= torques[i].amin(0) + 1e-5).all() and (hi >= torques[i].amax(0) - 1e-5).all()


def test_calibrated_copy_carries_z_into_the_default_bound(random_predictor):
    m = random_predictor
    c = calibrated_copy(m, 1.37)
    feats = torch.randn(5, m.config.input_dim, generator=torch.Generator().manual_seed(4))
    low, high = torch.full((2,), -10.0), torch.full((2,), 10.0)
    for a, b in zip(c.bound(feats, low, high), m.bound(feats, low, high, z=1.37)):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="finite"):
        calibrated_copy(m, math.inf)
