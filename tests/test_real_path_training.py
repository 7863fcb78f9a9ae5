"""scripts/real_path_training.py: the estimated-vs-exact comparison's paired gap and its target."""

import importlib.util
from pathlib import Path

import pytest

spec = importlib.util.spec_from_file_location("real_path_training", Path(__file__).parents[1] / "scripts" / "real_path_training.py")
rpt = importlib.util.module_from_spec(spec)
spec.loader.exec_module(rpt)


def _row(seed, f, m, epe=2.0):
    return {"run": f"r{seed}", "seed": seed, "epe": epe, "friction_d_err": f, "mass_d_err": m,
            "friction_ridge": f - 2, "mass_ridge": m - 2}


def test_the_paired_gap_is_estimated_minus_exact_per_seed_and_judges_the_one_bin_target():
    exact = [_row(0, 8.0, 7.0), _row(1, 9.0, 8.0)]
    est = [_row(0, 8.5, 9.0), _row(1, 9.5, 9.0)]
    c = rpt.compare(exact, est)
    assert c["gap"]["friction_d_err"]["mean"] == pytest.approx(0.5)
    assert c["gap"]["friction_d_err"]["se"] == pytest.approx(0.0)
    assert c["gap"]["mass_d_err"]["mean"] == pytest.approx(1.5)
    assert c["gap"]["mass_d_err"]["se"] == pytest.approx(0.5)
    assert c["target_within_1_bin"] == {"friction": True, "mass": False}


def test_runs_of_different_seeds_or_counts_are_refused():
    with pytest.raises(SystemExit, match="pair by seed"):
        rpt.compare([_row(0, 8, 8)], [_row(1, 8, 8)])
    with pytest.raises(SystemExit, match="--exact has 2 runs and --estimated 1"):
        rpt.compare([_row(0, 8, 8), _row(1, 8, 8)], [_row(0, 8, 8)])
