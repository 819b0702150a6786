"""Cellbot physics: duties -> field -> rolling -> motion, checked against analytic answers."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cellbot.sim.physics import (
    CellbotPhysics,
    CoilField,
    RollingMotion,
    reference_duties,
    rolling_field,
    rolling_heading_and_rate,
    rotation_per_substep,
)
from cellbot.sim.scenario import Scenario

A0 = 4.8
RATE_S = 1e-4  # duty sample period (10 kHz, finer than any firmware rate)


def ideal(**physics) -> Scenario:
    """No disturbance, no lag, no misalignment: the paper's model exactly."""
    base = Scenario()
    quiet = dict(
        rolling_um_per_cycle=A0,
        gain_x=1.0,
        gain_y=1.0,
        gain_slope_per_hz=0.0,
        flow_x_um_s=0.0,
        flow_y_um_s=0.0,
        heading_bias_um_per_cycle=0.0,
        diffusion_um2_s=0.0,
        latency_s=0.0,
        adhesion_below_hz=0.0,
        coil_to_stage_rotation_rad=0.0,
        coil_to_stage_handedness=1,
    )
    quiet.update(physics)
    return replace(
        base, physics=replace(base.physics, **quiet), rig=replace(base.rig, coil_time_constant_s=0.0)
    )


def drive(physics, t0, t1, frequency_hz, heading_rad, amplitude=0.8, chirality=1):
    """Samples every RATE_S from t0 to t1 inclusive, as a firmware hands them over."""
    t = t0 + RATE_S * np.arange(round((t1 - t0) / RATE_S) + 1)
    physics.advance(t1, t, reference_duties(t, frequency_hz, heading_rad, amplitude, chirality))


def displacement(physics, t0, t1, **command):
    start = physics.position_um.copy()
    drive(physics, t0, t1, **command)
    return physics.position_um - start


def direction(angle_rad):
    return np.array([np.cos(angle_rad), np.sin(angle_rad)])


@pytest.mark.parametrize("heading_rad", [0.0, 0.5, 2.0, -2.6])
@pytest.mark.parametrize("frequency_hz", [1.0, 3.5])
def test_constant_command_without_disturbance_gives_the_analytic_path(heading_rad, frequency_hz):
    physics = CellbotPhysics(ideal())
    drive(physics, 0.0, 0.2, frequency_hz=frequency_hz, heading_rad=heading_rad)  # field established
    moved = displacement(physics, 0.2, 2.2, frequency_hz=frequency_hz, heading_rad=heading_rad)
    expected = A0 * frequency_hz * 2.0 * direction(heading_rad)
    np.testing.assert_allclose(moved, expected, atol=1e-3 * np.linalg.norm(expected))
    np.testing.assert_allclose(physics.true_velocity_um_s, expected / 2.0, rtol=1e-3, atol=1e-6)


def test_the_reference_rolling_field_rolls_along_d_at_f():
    t = np.arange(0, 1.0, RATE_S)
    for heading, f in [(0.3, 2.0), (-1.9, 4.5)]:
        field = rolling_field(t, f, heading, amplitude=0.7)
        rotation, magnitude = rotation_per_substep(field[0], field[1:], 100)
        h, rate = rolling_heading_and_rate(rotation / (100 * RATE_S), chirality=1)
        np.testing.assert_allclose(rate[:-1], f, rtol=1e-6)
        np.testing.assert_allclose(np.angle(np.exp(1j * (h - heading))), 0.0, atol=1e-9)
        np.testing.assert_allclose(magnitude, 0.7, rtol=1e-9)


def test_field_and_bot_chirality_each_reverse_the_motion():
    for field_c, bot_c, sign in [(1, 1, 1), (-1, 1, -1), (1, -1, -1), (-1, -1, 1)]:
        physics = CellbotPhysics(ideal(chirality=bot_c))
        moved = displacement(physics, 0.0, 1.0, frequency_hz=2.0, heading_rad=0.4, chirality=field_c)
        assert moved @ direction(0.4) == pytest.approx(sign * A0 * 2.0, rel=2e-3)


def test_a_static_field_or_a_field_spinning_about_z_does_not_move_the_bot():
    physics = CellbotPhysics(ideal())
    t = np.arange(0, 1.0, RATE_S)
    physics.advance(1.0, t[:1], np.array([[0.5, -0.5, 0.2, -0.2, 0.7, -0.7]]))
    assert np.allclose(physics.position_um, 0.0)
    spinning = CellbotPhysics(ideal())
    spin = np.stack([np.cos(2 * np.pi * 3 * t), np.sin(2 * np.pi * 3 * t), 0 * t], 1)[:, [0, 0, 1, 1, 2, 2]]
    spinning.advance(1.0, t, spin * [1, -1, 1, -1, 1, -1])
    assert np.allclose(spinning.position_um, 0.0)


@settings(derandomize=True, max_examples=25, deadline=None)
@given(
    rotation_rad=st.floats(-np.pi, np.pi),
    handedness=st.sampled_from([-1, 1]),
    heading_rad=st.floats(-np.pi, np.pi),
    frequency_hz=st.floats(0.5, 5.0),
)
def test_a_known_misalignment_rotates_the_motion_by_that_much(
    rotation_rad, handedness, heading_rad, frequency_hz
):
    physics = CellbotPhysics(
        ideal(coil_to_stage_rotation_rad=rotation_rad, coil_to_stage_handedness=handedness)
    )
    drive(physics, 0.0, 0.1, frequency_hz=frequency_hz, heading_rad=heading_rad)
    moved = displacement(physics, 0.1, 0.6, frequency_hz=frequency_hz, heading_rad=heading_rad)
    expected_angle = rotation_rad + handedness * heading_rad
    np.testing.assert_allclose(
        moved, A0 * frequency_hz * 0.5 * direction(expected_angle), atol=2e-3 * frequency_hz
    )


def test_brownian_displacement_variance_is_2_d_t_per_axis():
    d_um2_s, interval_s, count = 0.5, 0.2, 4000
    physics = CellbotPhysics(ideal(diffusion_um2_s=d_um2_s), seed=11)
    steps = np.empty((count, 2))
    for i in range(count):
        start = physics.position_um.copy()
        physics.advance((i + 1) * interval_s)
        steps[i] = physics.position_um - start
    expected = 2 * d_um2_s * interval_s
    tolerance = 5 * expected * np.sqrt(2 / (count - 1))  # five standard errors of a sample variance
    np.testing.assert_allclose(steps.var(axis=0, ddof=1), expected, atol=tolerance)
    assert np.abs(steps.mean(axis=0)).max() < 5 * np.sqrt(expected / count)
    assert abs(np.corrcoef(steps.T)[0, 1]) < 5 / np.sqrt(count)


def test_flow_moves_the_bot_at_rest_and_motion_is_deterministic_under_a_seed():
    scenario = ideal(flow_x_um_s=1.5, flow_y_um_s=-0.5, diffusion_um2_s=0.3)
    runs = []
    for seed in (4, 4, 5):
        physics = CellbotPhysics(scenario, seed=seed)
        physics.advance(10.0)
        runs.append(physics.position_um)
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    np.testing.assert_allclose(runs[0], [15.0, -5.0], atol=5 * np.sqrt(2 * 0.3 * 10))


def test_the_result_does_not_depend_on_how_the_run_is_chunked():
    scenario = Scenario()  # every default disturbance, lag and latency on
    t = np.arange(0, 2.0, RATE_S)
    duties = reference_duties(t, 3.0, 1.1, 0.8)
    whole = CellbotPhysics(scenario)
    whole.advance(2.0, t, duties)
    chunked = CellbotPhysics(scenario)
    for k in range(
        40
    ):  # 50 ms pieces, each handing over its samples up to and including its end, as a firmware
        inside = slice(500 * k + (k > 0), 500 * (k + 1) + 1)
        chunked.advance((k + 1) * 0.05, t[inside], duties[inside])
    np.testing.assert_allclose(chunked.position_um, whole.position_um, atol=1e-9)


def test_samples_after_the_end_time_are_kept_for_the_next_advance():
    t = np.arange(0, 1.0, RATE_S)
    duties = reference_duties(t, 2.0, 0.0, 0.8)
    early = CellbotPhysics(ideal())
    early.advance(0.5, t, duties)  # hands over the second half ahead of time
    early.advance(1.0)
    exact = CellbotPhysics(ideal())
    exact.advance(0.5, t[t <= 0.5], duties[t <= 0.5])
    exact.advance(1.0, t[t > 0.5], duties[t > 0.5])
    np.testing.assert_allclose(early.position_um, exact.position_um, atol=1e-12)


def test_latency_delays_the_response_by_the_configured_time():
    physics = CellbotPhysics(ideal(latency_s=0.2))
    assert np.allclose(displacement(physics, 0.0, 0.19, frequency_hz=2.0, heading_rad=0.0), 0.0)
    drive(physics, 0.19, 0.4, frequency_hz=2.0, heading_rad=0.0)
    moved = displacement(physics, 0.4, 1.4, frequency_hz=2.0, heading_rad=0.0)
    np.testing.assert_allclose(moved, [A0 * 2.0, 0.0], atol=1e-2)


def test_step_out_above_the_field_scaled_cutoff():
    physics = CellbotPhysics(ideal(stepout_hz_at_full_field=5.0))
    for f, amplitude in [(3.0, 0.8), (6.0, 0.8), (6.0, 1.0)]:
        drive(
            physics,
            physics.time_s,
            physics.time_s + 0.2,
            frequency_hz=f,
            heading_rad=0.0,
            amplitude=amplitude,
        )
        moved = displacement(
            physics,
            physics.time_s,
            physics.time_s + 1.0,
            frequency_hz=f,
            heading_rad=0.0,
            amplitude=amplitude,
        )
        cutoff = 5.0 * amplitude
        rate = f if f <= cutoff else f - np.sqrt(f**2 - cutoff**2)
        assert moved[0] == pytest.approx(A0 * rate, rel=2e-3)


def test_the_ground_truth_takes_the_coils_field_loss_and_its_earlier_step_out():
    # 4.5 Hz through coils of 15 ms: the settled field is 8 % smaller, the step-out 4.8 -> 4.42 Hz
    scenario = ideal(stepout_hz_at_full_field=4.8)
    scenario = replace(scenario, rig=replace(scenario.rig, coil_time_constant_s=0.015))
    physics = CellbotPhysics(scenario)
    drive(physics, 0.0, 0.3, frequency_hz=4.5, heading_rad=0.4, amplitude=1.0)
    moved = displacement(physics, 0.3, 1.3, frequency_hz=4.5, heading_rad=0.4, amplitude=1.0)
    motion = RollingMotion(scenario.physics)
    truth = motion.commanded_velocity(0.4, 4.5, 1.0, coil_time_constant_s=0.015)
    np.testing.assert_allclose(moved, truth, rtol=5e-3)
    assert np.linalg.norm(motion.commanded_velocity(0.4, 4.5, 1.0)) > 1.15 * np.linalg.norm(moved)


def test_adhesion_keeps_a_slowly_turned_bot_in_place():
    physics = CellbotPhysics(ideal(adhesion_below_hz=1.5))
    assert np.allclose(displacement(physics, 0.0, 1.0, frequency_hz=1.0, heading_rad=0.3), 0.0)
    assert np.linalg.norm(displacement(physics, 1.0, 2.0, frequency_hz=2.0, heading_rad=0.3)) > A0


def test_the_physics_follows_the_wiring_a_reversed_coil_pair_mirrors_x():
    scenario = ideal()
    mirrored = replace(scenario, rig=replace(scenario.rig, coil_wiring=[-1.0, 1.0, 1.0, -1.0, 1.0, -1.0]))
    moved = displacement(CellbotPhysics(mirrored), 0.0, 1.0, frequency_hz=2.0, heading_rad=0.5)
    np.testing.assert_allclose(moved / np.linalg.norm(moved), direction(np.pi - 0.5), atol=2e-3)


def test_coil_current_lag_is_first_order_with_the_time_constant():
    coil = CoilField([1, -1, 1, -1, 1, -1], time_constant_s=2e-3)
    coil.push([0.0], [[1.0, -1.0, 0, 0, 0, 0]])
    grid = np.arange(1, 101) * 1e-4
    field = coil.sample(grid, 1e-4)
    np.testing.assert_allclose(field[:, 0], 1 - np.exp(-grid / 2e-3), atol=1e-12)
    assert np.all(field[:, 1:] == 0)


def test_the_disturbance_is_smooth_in_heading_and_frequency_but_not_linear_in_the_command():
    motion = RollingMotion(Scenario().physics)
    heading, f = (
        g.ravel() for g in np.meshgrid(np.linspace(0, 2 * np.pi, 160, endpoint=False), [1, 2, 3, 4, 5.0])
    )
    v = motion.commanded_velocity(heading, f, amplitude=0.8)
    ones, c, s, c2, s2 = (
        np.ones_like(f),
        np.cos(heading),
        np.sin(heading),
        np.cos(2 * heading),
        np.sin(2 * heading),
    )
    linear = np.column_stack([f * c, f * s, ones])  # the paper's linear model
    smooth = np.column_stack([f * c, f * s, ones, f * f * c, f * f * s, f * c2, f * s2])
    for features, lower, upper in [(linear, 1.0, np.inf), (smooth, 0.0, 1e-9)]:
        residual = v - features @ np.linalg.lstsq(features, v, rcond=None)[0]
        assert lower <= np.abs(residual).mean() < upper  # a GP on (heading, f) has something real to learn


def test_the_simulated_velocity_matches_the_ground_truth_model():
    scenario = Scenario()
    physics = CellbotPhysics(replace(scenario, physics=replace(scenario.physics, diffusion_um2_s=0.0)))
    drive(physics, 0.0, 1.2, frequency_hz=3.0, heading_rad=0.7)
    moved = displacement(physics, 1.2, 2.2, frequency_hz=3.0, heading_rad=0.7)
    np.testing.assert_allclose(
        moved, RollingMotion(scenario.physics).commanded_velocity(0.7, 3.0, 0.8), rtol=5e-3
    )


@pytest.mark.parametrize(
    "t_s, duties, message",
    [
        ([0.0, 0.1], np.zeros((2, 5)), "give (2, 6)"),
        ([0.0], [[1.5, 0, 0, 0, 0, 0]], "-1..1"),
        ([0.2, 0.1], np.zeros((2, 6)), "non-decreasing"),
        ([0.0], [[np.nan, 0, 0, 0, 0, 0]], "finite"),
    ],
)
def test_bad_duty_samples_are_refused_with_a_clear_error(t_s, duties, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        CellbotPhysics(Scenario()).advance(1.0, t_s, duties)


def test_time_only_moves_forward():
    physics = CellbotPhysics(Scenario())
    physics.advance(1.0)
    with pytest.raises(ValueError, match="only moves forward"):
        physics.advance(0.5)
