import numpy as np
import pytest

from densephys.experiments import ExperimentError
from densephys.experiments.novel_task import paired_gap, _paired_verdict


def test_paired_gap_pairs_trials_and_seeds():
    rng = np.random.default_rng(0)
    trial_difficulty = rng.uniform(0.0, 0.05, size=100)  # shared by every method: cancels in a pair
    errors = {"densephysnet": {s: list(trial_difficulty + 0.001 * s) for s in (0, 1, 2)},
              "pushnet": {s: list(trial_difficulty + 0.002 + 0.001 * s) for s in (0, 2)},
              "prior": {-1: list(trial_difficulty + 0.004)}}
    g = paired_gap(errors, "densephysnet", "pushnet")
    assert g["seeds"] == [0, 2] and g["trials"] == 100  # seed 1 has no pushnet run: left out
    assert g["mean"] == pytest.approx(0.002) and g["se"] == pytest.approx(0.0, abs=1e-12)
    # the reference pairs with every seed: mean over seeds of 0.004 - 0.001 s
    g = paired_gap(errors, "densephysnet", "prior")
    assert g["seeds"] == [0, 1, 2] and g["mean"] == pytest.approx(0.003)
    assert "below by more than 2 standard errors" in _paired_verdict(g)
    # the seeds' spread of the row means (std 0.001) would not separate these rows; pairing does
    # whenever the trial-level gap is consistent, and it does not when the gap is noise
    noise = np.resize([0.01, -0.01], 100)  # a gap of 1 cm either way, averaging to 0
    noisy = {"densephysnet": {0: list(trial_difficulty)}, "inverse": {0: list(trial_difficulty + noise)}}
    g = paired_gap(noisy, "densephysnet", "inverse")
    assert g["mean"] == pytest.approx(0.0, abs=1e-12) and g["se"] == pytest.approx(np.std(noise, ddof=1) / 10)
    assert "within 2 standard errors" in _paired_verdict(g)
    flipped = {"densephysnet": noisy["inverse"], "inverse": {0: list(trial_difficulty - 0.003)}}
    assert "above by more than 2 standard errors" in _paired_verdict(paired_gap(flipped, "densephysnet", "inverse"))
    assert paired_gap(errors, "densephysnet", "densephysnet_slide") is None
    assert _paired_verdict(None) == "paired: not available"


def test_paired_gap_refuses_different_trials():
    errors = {"densephysnet": {0: [0.01, 0.02]}, "inverse": {0: [0.01, 0.02, 0.03]}}
    with pytest.raises(ExperimentError, match=r"'densephysnet' and 'inverse' at seed 0: 2 against 3 trials"):
        paired_gap(errors, "densephysnet", "inverse")
