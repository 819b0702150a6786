"""The must-show on the real recording: held-out whole sweep cycles."""

import numpy as np
import pytest

from cellbot.learning import CellbotModel, cross_validate, estimate_lag, sweep_cycles


def test_sweep_cycles_are_the_fifteen_heading_sweeps(lab_dataset):
    cycles = sweep_cycles(lab_dataset)
    assert np.bincount(cycles).tolist() == [160] * 15


def test_calibration_learns_the_rigs_heading_convention(lab_dataset):
    model = CellbotModel.fit(lab_dataset, with_gp=False)
    c = model.calibration
    # the recorder's heading is ~90-100 deg from the motion; in stage frame (y up) the map is a proper rotation
    assert 85 < np.degrees(c.rotation_rad) < 105
    assert c.handedness == 1
    assert 13 < c.a0_hat < 16  # px/s per Hz
    assert 0.5 < model.lag_s < 1.5  # the file's velocity is a 15-frame backward difference


@pytest.fixture(scope="module")
def held_out(lab_dataset):
    lag = estimate_lag(lab_dataset)
    return cross_validate(lab_dataset, sweep_cycles(lab_dataset), lambda d: CellbotModel.fit(d, lag_s=lag))


def test_gp_beats_the_calibrated_linear_model_on_held_out_cycles(held_out):
    assert held_out["folds"] == 15
    for axis in ("x", "y"):
        assert held_out["mae"][axis] < 0.9 * held_out["linear_mae"][axis]


def test_uncertainty_bands_cover_about_as_a_gaussian_would(held_out):
    print("held-out coverage", held_out["within_1sigma"], held_out["within_2sigma"])
    assert 0.6 < held_out["within_1sigma"] < 0.85
    assert 0.9 < held_out["within_2sigma"] < 0.99
