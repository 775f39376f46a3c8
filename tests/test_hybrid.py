"""The hybrid switch (safefilters.hybrid) and SLIDE's fallback to Robust-RA (slide.hybrid_deploy)."""

import numpy as np
import pytest
import torch

from safefilters.hybrid import HybridSwitch, HypothesisMonitor, SwitchConfig


def test_hysteresis_on_a_scripted_sequence():
    """Enter after 2 violations (> 0.5) among the last 3 observed steps; back after 3 clean ones.
    A None step is unobserved: it changes nothing; NaN counts as a violation."""
    m = HypothesisMonitor(SwitchConfig(tolerance=0.5, window=3, enter_after=2, exit_after=3))
    script = [  # (excess, observed, robust after the step)
        (0.0, True, False),
        (1.0, True, False),
        (0.2, True, False),
        (0.0, True, False),  # ring: 1 of 3 fade out
        (0.9, True, False),
        (0.0, None, False),
        (0.7, True, True),  # 2 in window (unobserved skipped): enter
        (0.0, True, True),
        (0.0, True, True),
        (2.0, True, True),  # a violation resets the clean count
        (0.0, True, True),
        (0.0, None, True),
        (0.0, True, True),
        (0.0, True, False),  # 3 clean observed: back
        (0.6, True, False),
        (float("nan"), True, True),  # a fresh window; NaN is the second violation
    ]
    seen = []
    for excess, observed, _ in script:
        robust, reason = m.update(np.array([excess]), None if observed else np.array([False]))
        seen.append(bool(robust[0]))
    assert seen == [r for _, _, r in script]
    assert reason[0].startswith("monitor signal not finite")


def test_reasons_name_entering_and_returning():
    m = HypothesisMonitor(SwitchConfig(tolerance=0.0, window=1, enter_after=1, exit_after=1))
    assert m.update(np.array([1.0, 0.0]))[1].tolist()[0].startswith("entered robust")
    robust, reason = m.update(np.array([0.0, 0.0]))
    assert robust.tolist() == [False, False] and reason[0].startswith("returned")


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"window": 0}, "window"),
        ({"enter_after": 4, "window": 3}, "enter_after"),
        ({"exit_after": 1.5}, "exit_after"),
        ({"tolerance": float("nan")}, "tolerance"),
        ({"tolerance": -1.0}, "tolerance"),
        ({"window": True}, "window"),
    ],
)
def test_config_refuses_bad_values(kwargs, field):
    with pytest.raises(ValueError, match=f"SwitchConfig.{field}"):
        SwitchConfig(**kwargs)


def test_switch_never_returns_nonfinite_or_out_of_box_actions_and_says_why():
    excess = {"v": np.zeros(4)}
    primary = lambda s: np.array([[1.0, 1.0], [np.nan, 0.0], [np.nan, 0.0], [50.0, -50.0]])  # noqa: E731
    robust = lambda s: np.array([[-1.0, -1.0], [-2.0, -2.0], [np.inf, 0.0], [0.0, 0.0]])  # noqa: E731
    sw = HybridSwitch(
        primary,
        robust,
        lambda s: (excess["v"], np.ones(4, bool)),
        [-5.0, -5.0],
        [5.0, 5.0],
        SwitchConfig(tolerance=0.0, window=1, enter_after=1, exit_after=2),
    )
    a = sw(np.zeros((4, 8)))
    assert np.isfinite(a).all() and (np.abs(a) <= 5.0).all()
    np.testing.assert_allclose(a, [[1, 1], [-2, -2], [0, 0], [5, -5]])
    r = sw.last_report
    assert r.extras["acting"].tolist() == ["primary", "robust", "primary", "primary"]
    assert "other controller" in r.extras["reason"][1] and "box centre" in r.extras["reason"][2]
    assert r.solver_status[2] == "failed" and r.fallback_used.tolist() == [False, True, True, False]
    excess["v"] = np.array([1.0, 0.0, 0.0, 1.0])  # rows 0 and 3 leave the prediction
    a = sw(np.zeros((4, 8)))
    assert sw.last_report.extras["acting"].tolist() == ["robust", "robust", "primary", "robust"]
    assert sw.last_report.extras["reason"][0].startswith("entered robust")
    np.testing.assert_allclose(a[[0, 3]], [[-1, -1], [0, 0]])
    with pytest.raises(ValueError, match="box"):
        HybridSwitch(primary, robust, None, [1.0], [0.0])


def test_human_torque_is_recovered_from_consecutive_states(scene):
    from slide.hybrid_deploy import infer_human_torque

    gen = torch.Generator().manual_seed(0)
    x, _ = scene.sample_starts(64, gen)
    x[:, 6:] += torch.randn(64, 2, generator=gen, dtype=x.dtype)  # moving arms
    u = (torch.rand(64, 2, generator=gen, dtype=x.dtype) * 2 - 1) * 10
    u_hat, ok = infer_human_torque(scene, x, scene.step(x, torch.zeros_like(u), u))
    assert ok.all() and torch.allclose(u_hat, u, atol=1e-6)


def test_slide_hybrid_method_runs_in_the_closed_loop(scene):
    from comparisons.evaluate import Trials, run_closed_loop
    from comparisons.methods import build, missing_artifact

    if missing_artifact("slide-hybrid"):
        pytest.skip(missing_artifact("slide-hybrid"))
    ctl = build("slide-hybrid", scene)
    reports = []
    out = run_closed_loop(
        scene,
        ctl,
        "adversarial",
        Trials.sample(scene, 6, 3),
        on_step=lambda k, x, ur, uh, a: reports.append(ctl.last_report),
    )
    assert out.collision.shape == (6,)
    assert all(set(r.extras["acting"]) <= {"primary", "robust"} for r in reports)
    assert not reports[0].extras["observed"].any()  # nothing to compare on the first step
    assert reports[1].extras["observed"].all()


def test_start_robust_hands_over_only_after_clean_evidence():
    m = HypothesisMonitor(SwitchConfig(tolerance=0.0, window=2, enter_after=1, exit_after=2, start_robust=True))
    m.reset(1)
    seq = [(0.0, False), (0.0, True), (1.0, True), (0.0, True), (0.0, True)]  # (excess, observed)
    got = [bool(m.update(np.array([e]), np.array([o]))[0][0]) for e, o in seq]
    assert got == [True, True, True, True, False]
