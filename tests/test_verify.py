"""`slide verify` (comparisons.verify): the Clopper-Pearson bound against independent references,
the records, and the command end to end on a few starts."""

import json

import numpy as np
import pytest
from scipy.stats import binomtest

from comparisons.verify import clopper_pearson_lower, rate_record


@pytest.mark.parametrize("k, n", [(1, 1), (3, 10), (95, 100), (480, 500), (7, 7), (250, 500)])
def test_lower_bound_matches_scipy_exact_interval(k, n):
    """A one-sided 95% lower bound is the lower end of the two-sided exact 90% interval."""
    ref = binomtest(k, n).proportion_ci(confidence_level=0.90, method="exact").low
    assert clopper_pearson_lower(k, n) == pytest.approx(ref, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("n", [1, 10, 500])
def test_lower_bound_of_all_successes_has_a_closed_form(n):
    """k = n: P(X = n | p) = p^n = 0.05 at the bound, so p = 0.05^(1/n)."""
    assert clopper_pearson_lower(n, n) == pytest.approx(0.05 ** (1 / n), rel=1e-9)
    assert clopper_pearson_lower(0, n) == 0.0


def test_lower_bound_refuses_bad_input():
    for args, what in (((3, 2), "successes"), ((-1, 5), "successes"), ((1, 0), "trials"), ((1.5, 4), "integer")):
        with pytest.raises(ValueError, match=what):
            clopper_pearson_lower(*args)
    with pytest.raises(ValueError, match="confidence"):
        clopper_pearson_lower(1, 2, confidence=1.0)


def test_rate_record():
    ok = np.array([True, True, False, True])
    rows = np.array([True, True, True, False])
    r = rate_record(ok, rows)
    assert (r["n"], r["safe_and_reach"], r["rate"]) == (3, 2, 2 / 3)
    assert r["lower95"] == pytest.approx(clopper_pearson_lower(2, 3))
    assert rate_record(ok, np.zeros(4, bool))["rate"] is None


def test_verify_command_end_to_end(tmp_path):
    from comparisons.cli import main
    from comparisons.methods import missing_artifact

    if missing_artifact("robust-ra"):
        pytest.skip(missing_artifact("robust-ra"))
    assert main(["verify", "--method", "robust-ra", "--starts", "6", "--seed", "5", "--out", str(tmp_path)]) == 0
    rec = json.loads((tmp_path / "verify.json").read_text())["records"][0]
    assert set(rec["opponents"]) == {"learned adversary", "influenceable", "stubborn", "adversarial"}
    for r in rec["opponents"].values():
        assert r["certified"]["n"] + r["uncertified"]["n"] == 6
    assert (tmp_path / "certified_starts_robust-ra.png").stat().st_size > 1000
    md = (tmp_path / "verify.md").read_text()
    assert "Clopper-Pearson" in md and "slide verify --method robust-ra" in md and "--starts 6" in md


def test_commands_refuse_bad_arguments(capsys):
    from comparisons.cli import main

    assert main(["verify", "--method", "nope"]) == 2
    assert "unknown policy method" in capsys.readouterr().err
    assert main(["verify", "--method", "robust-ra", "--predictors", "somewhere"]) == 2
    assert "belief games" in capsys.readouterr().err
    assert main(["calibrate-bound", "--alphas", "0.1,1.5"]) == 2
    assert "alpha" in capsys.readouterr().err
    assert main(["calibrate-bound", "--alphas", "0.1", "--write-alpha", "0.2"]) == 2
    assert "not among --alphas" in capsys.readouterr().err
    assert main(["calibrate-bound", "--seed", "1"]) == 2
    assert "training data" in capsys.readouterr().err


def test_coverage_files_are_strict_json_with_an_unattainable_coverage_as_null(tmp_path):
    """Five calibration points cannot give 95% coverage (split conformal needs rank ceil(6 * 0.95) = 6 > 5):
    z is infinite, the bound the whole torque box. coverage.json stays strict JSON, that z as null; the markdown
    shows it as inf."""
    from comparisons.cli.verify import write_coverage
    from slide.conformal import conformal_quantile

    z = conformal_quantile(np.random.default_rng(0).random(5), 0.05)
    assert z == float("inf")
    cell = {"coverage": 1.0, "width": [20.0, 20.0]}
    humans = {h: cell for h in ("influenceable", "stubborn", "adversarial")}
    rec = {
        "calibration": {"trajectories": 5, "seed": 101},
        "test": {"influenceable": {"trajectories": 1}},
        "delta": 0.05,
        "predictors_results": {
            "cbp": {
                "paper_z": 1.0,
                "paper": humans,
                "calibrated": {"0.05": {"z": z, **humans}, "0.05-marginal": {"z": z, **humans}},
            }
        },
        "command": "slide calibrate-bound",
        "commit": "x",
        "wall_time_s": 1.0,
    }
    md = write_coverage(tmp_path, rec, [0.05])

    def refuse(name):
        raise AssertionError(f"non-strict JSON constant {name}")

    back = json.loads((tmp_path / "coverage.json").read_text(), parse_constant=refuse)
    cal = back["predictors_results"]["cbp"]["calibrated"]
    assert cal["0.05"]["z"] is None and cal["0.05-marginal"]["z"] is None and "inf" in back["z_null_means"]
    assert "| cbp | training-conditional (δ = 0.05), 1 − α = 0.95 | inf |" in md
    assert (tmp_path / "coverage.md").read_text() == md
