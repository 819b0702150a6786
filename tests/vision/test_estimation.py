"""Causal Savitzky-Golay velocity: exact on polynomials, scipy's filter on uniform spacing, robust to gaps."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import savgol_coeffs

from cellbot.estimation import StateEstimator, endpoint_derivative


def test_equals_scipy_savgol_on_uniform_spacing():
    rng = np.random.default_rng(3)
    t = np.arange(7) * 0.1
    y = rng.normal(size=7)
    expected = savgol_coeffs(7, 2, deriv=1, delta=0.1, pos=6, use="dot") @ y
    assert endpoint_derivative(t, y, 2) == pytest.approx(expected, rel=1e-9)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    gaps=st.lists(st.floats(0.02, 0.4), min_size=6, max_size=6),
    a=st.floats(-50, 50),
    b=st.floats(-50, 50),
    c=st.floats(-20, 20),
)
def test_exact_for_a_quadratic_at_irregular_times(gaps, a, b, c):
    t = np.concatenate([[10.0], 10.0 + np.cumsum(gaps)])
    x = a + b * t + c * t**2
    assert endpoint_derivative(t, x, 2) == pytest.approx(
        b + 2 * c * t[-1], abs=1e-6 * (1 + abs(b) + abs(c) * 200)
    )


def test_estimator_tracks_constant_velocity_with_dropped_frames():
    est = StateEstimator(window=7, polyorder=2)
    times = [0.0, 0.1, 0.2, 0.4, 0.5, 0.55, 0.7, 0.8]  # a dropped frame and a late one
    states = [est.update(t, (3.0 + 12.0 * t, -1.0 - 4.0 * t)) for t in times]
    assert [s.valid for s in states] == [False] * 6 + [True, True]
    assert states[-1].vx_um_s == pytest.approx(12.0) and states[-1].vy_um_s == pytest.approx(-4.0)
    assert (states[-1].x_um, states[-1].y_um) == (3.0 + 12.0 * 0.8, -1.0 - 4.0 * 0.8)


def test_filtered_velocity_is_less_noisy_than_a_finite_difference():
    rng = np.random.default_rng(11)
    t = np.arange(400) * 0.1
    x = 5.0 * t + rng.normal(0, 0.5, t.size)
    est = StateEstimator(window=9, polyorder=1)
    v = np.array([est.update(ti, (xi, 0.0)).vx_um_s for ti, xi in zip(t, x)])[20:]
    finite = (np.diff(x) / 0.1)[19:]
    assert np.mean(v) == pytest.approx(5.0, abs=0.2)
    assert np.std(v) < np.std(finite) / 3


def test_missed_detection_is_invalid_and_keeps_the_last_position():
    est = StateEstimator(window=3, polyorder=1)
    for t in (0.0, 0.1, 0.2):
        est.update(t, (t, 0.0))
    lost = est.update(0.3, None)
    assert not lost.valid and lost.x_um == pytest.approx(0.2) and math.isnan(lost.vx_um_s)
    assert est.update(0.4, (0.4, 0.0)).valid  # the window still holds the detections before the miss


def test_long_gap_starts_a_new_window():
    est = StateEstimator(window=3, polyorder=1, max_gap_s=0.5)
    for t in (0.0, 0.1, 0.2):
        est.update(t, (0.0, 0.0))
    assert not est.update(2.0, (50.0, 0.0)).valid  # a jump after a long gap is not a velocity


def test_out_of_order_detection_is_ignored_and_counted():
    est = StateEstimator(window=3, polyorder=1)
    for t in (0.0, 0.1, 0.2):
        est.update(t, (t, 0.0))
    assert not est.update(0.15, (9.0, 9.0)).valid
    assert est.out_of_order == 1
    assert est.update(0.3, (0.3, 0.0)).vx_um_s == pytest.approx(1.0)


@pytest.mark.parametrize("kwargs", [{"window": 3, "polyorder": 2}, {"polyorder": 0}, {"max_gap_s": 0.0}])
def test_bad_parameters_are_refused(kwargs):
    with pytest.raises(ValueError):
        StateEstimator(**kwargs)
