import numpy as np
import pytest

from cellbot.control.script import CommandScript
from cellbot.learning import DataError, Dataset, SavitzkyGolayVelocity, align_commands, estimate_lag

from .conftest import circular_run, known_map


def _track(time_s, position):
    n = len(time_s)
    return Dataset.from_arrays(time_s, position, np.ones(n), np.zeros(n), np.zeros((n, 2)))


def test_savitzky_golay_recovers_a_smooth_velocity_from_noisy_irregular_frames():
    rng = np.random.default_rng(0)
    time_s = np.cumsum(rng.uniform(0.07, 0.13, 600))
    truth = np.column_stack([20 * np.cos(0.5 * time_s), 10 * np.ones_like(time_s)])
    position = np.column_stack([40 * np.sin(0.5 * time_s), 10 * time_s]) + rng.normal(0, 0.5, (600, 2))
    velocity = SavitzkyGolayVelocity(window_s=1.5).estimate(_track(time_s, position))
    inner = slice(20, -20)
    assert np.mean(np.abs(velocity[inner] - truth[inner])) < 1.0
    naive = np.gradient(position, time_s, axis=0)
    assert np.mean(np.abs(velocity[inner] - truth[inner])) < 0.3 * np.mean(
        np.abs(naive[inner] - truth[inner])
    )


def test_savitzky_golay_adds_no_lag():
    time_s = np.arange(400) * 0.1
    position = np.column_stack([np.sin(time_s), np.zeros_like(time_s)])
    velocity = SavitzkyGolayVelocity(window_s=1.0).estimate(_track(time_s, position))
    lags = np.arange(-5, 6)
    errors = [np.mean(np.abs(np.roll(velocity[:, 0], k)[20:-20] - np.cos(time_s)[20:-20])) for k in lags]
    assert lags[int(np.argmin(errors))] == 0


def test_too_short_segment_gets_a_clear_error():
    with pytest.raises(DataError, match="too short"):
        SavitzkyGolayVelocity(window_s=5.0).estimate(_track(np.arange(10) * 0.1, np.zeros((10, 2))))


@pytest.mark.parametrize("lag_frames", [0, 3, 8])
def test_lag_is_found_and_alignment_undoes_the_apparent_rotation(lag_frames):
    gain = known_map(np.radians(95), (15.0, 12.0), 1)
    run = circular_run(gain, noise=1.0, lag_frames=lag_frames, cycles=2)
    lag = estimate_lag(run, max_lag_s=1.5)
    assert lag == pytest.approx(lag_frames * 0.1, abs=0.051)
    aligned = align_commands(run, lag)
    np.testing.assert_allclose(aligned.velocity, aligned.command @ gain.T, atol=5.0)


def test_align_pairs_each_velocity_with_the_command_lag_earlier():
    run = circular_run(np.eye(2), frequencies=(1, 2), steps=10)
    aligned = align_commands(run, 0.3)
    assert len(aligned) == len(run) - 3
    np.testing.assert_array_equal(aligned.heading_rad, run.heading_rad[:-3])
    np.testing.assert_array_equal(aligned.velocity, run.velocity[3:])


def test_negative_lag_is_refused():
    with pytest.raises(DataError, match="lag_s must be >= 0"):
        align_commands(circular_run(np.eye(2)), -0.1)


def _circular_training(lag_frames, seed, harmonic=2):
    """The shipped circular training's commands and the velocity they cause lag_frames later on a plant with
    a heading bias of the given harmonic, a frequency-dependent gain, a drift and Brownian-sized noise."""
    script = CommandScript.circular(f_max_hz=5.0, amplitude=1.0, step_s=0.1, sweeps=1)
    frequency = np.array([s.frequency_hz for s in script.steps])
    heading = np.array([s.heading_rad for s in script.steps])
    u = frequency[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
    cause = np.concatenate([np.repeat(u[:1], lag_frames, axis=0), u[: len(u) - lag_frames]])
    f, h = np.hypot(*cause.T), np.arctan2(cause[:, 1], cause[:, 0])
    velocity = (
        cause @ known_map(1.25, (5.6, 6.6), -1).T * (1 - 0.07 * (f - 3))[:, None]
        + 2.0 * f[:, None] * np.column_stack([np.cos(harmonic * h + 1), np.sin(harmonic * h + 1)])
        + [4.0, -4.0]
        + 3.0 * np.random.default_rng(seed).standard_normal(u.shape)
    )
    time_s = np.arange(len(u)) * 0.1
    return Dataset.from_arrays(time_s, np.cumsum(velocity * 0.1, axis=0), frequency, heading, velocity)


@pytest.mark.parametrize("lag_frames", [1, 2, 3])
def test_the_shipped_circular_training_tells_a_lag_from_a_rotation(lag_frames):
    """In sweeps of one direction a lag is a rotation the calibration absorbs (such runs gave a lag of 0 for
    every one of these); circular training alternates the direction, so its lag is found, to a quarter
    frame (the search's step), under a heading bias, a frequency-dependent gain and Brownian-sized noise."""
    for seed in range(4):
        assert abs(estimate_lag(_circular_training(lag_frames, seed)) - 0.1 * lag_frames) <= 0.025 + 1e-9


def test_a_heading_bias_the_linear_map_cannot_hold_does_not_move_the_lag():
    """Under a third-harmonic heading bias the lag scored with the linear map alone (harmonics=1) was off by
    a quarter frame or more in 7 of these 8 runs; scored with the heading's harmonics, none."""
    runs = [_circular_training(lag_frames, seed, harmonic=3) for lag_frames in (1, 2) for seed in range(4)]
    truth = np.repeat([0.1, 0.2], 4)
    harmonic = np.array([estimate_lag(run) for run in runs])
    linear = np.array([estimate_lag(run, harmonics=1) for run in runs])
    np.testing.assert_allclose(harmonic, truth, atol=1e-9)
    assert np.sum(np.abs(linear - truth) > 0.02) >= 6
