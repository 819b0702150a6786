import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cellbot.learning import ActuationCalibration, DataError

from .conftest import circular_run, known_map


@settings(max_examples=25, deadline=None)
@given(
    rotation_deg=st.floats(-179, 179),
    gain_x=st.floats(2, 30),
    gain_ratio=st.floats(0.6, 1.6),
    handedness=st.sampled_from([-1, 1]),
    drift=st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
    seed=st.integers(0, 1000),
)
def test_recovers_known_mapping_from_noisy_sweeps(rotation_deg, gain_x, gain_ratio, handedness, drift, seed):
    gains = (gain_x, gain_x * gain_ratio)
    run = circular_run(
        known_map(np.radians(rotation_deg), gains, handedness), drift, noise=0.1 * gain_x, seed=seed
    )
    fit = ActuationCalibration().fit(run.command, run.velocity)
    error_deg = (np.degrees(fit.rotation_rad) - rotation_deg + 180) % 360 - 180
    assert abs(error_deg) < 1.0
    assert fit.handedness == handedness
    np.testing.assert_allclose(fit.axis_gains, gains, rtol=0.02)
    np.testing.assert_allclose(fit.drift_, drift, atol=0.1 * gain_x)


def test_a0_hat_is_the_papers_mean_square_gain():
    run = circular_run(known_map(0.3, (10.0, 14.0), -1))
    fit = ActuationCalibration().fit(run.command, run.velocity)
    assert fit.a0_hat == pytest.approx(np.sqrt((10.0**2 + 14.0**2) / 2))
    summary = fit.summary()
    assert summary["handedness"] == -1 and summary["rotation_deg"] == pytest.approx(np.degrees(0.3))


def test_one_frequency_only_is_refused_with_the_fix():
    run = circular_run(np.eye(2), frequencies=(3,))
    with pytest.raises(DataError, match="at least two"):
        ActuationCalibration().fit(run.command, run.velocity)


def test_commands_along_one_line_are_refused():
    u = np.column_stack([np.repeat([1.0, 2.0, -1.0], 10), np.zeros(30)])
    with pytest.raises(DataError, match="two directions"):
        ActuationCalibration().fit(u, u)
