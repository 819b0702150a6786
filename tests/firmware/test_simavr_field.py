"""The coil duties of the real firmware make the commanded field: rotation frequency and plane,
phase continuity across commands, the watchdog, the limits."""

from __future__ import annotations

import numpy as np
import pytest

from cellbot import protocol as p
from tests.firmware.field_fit import angle_difference, field_on_grid, fit_rotation
from tests.firmware.lockstep_host import LockstepHost

pytestmark = pytest.mark.simavr

RATE_HZ = 8_000


def _roll(host, f, heading, amplitude, duration_s):
    host.request(p.SetRolling(frequency_hz=f, heading_rad=heading, amplitude=amplitude))
    for _ in range(int(duration_s / 0.1)):
        host.send(p.Heartbeat())
        host.advance(0.1)


@pytest.mark.parametrize("f, heading, amplitude", [(2.5, 0.75, 0.5), (7.0, -2.0, 0.8), (19.0, 3.0, 1.0)])
def test_reconstructed_field_rotates_at_the_commanded_frequency_in_the_commanded_plane(firmware, f, heading,
                                                                                       amplitude):
    host = LockstepHost(firmware)
    host.advance(0.01)
    start = firmware.time_s + 0.01
    _roll(host, f, heading, amplitude, 1.0)
    t, d = host.duty_samples()
    grid = np.arange(start, firmware.time_s, 1 / RATE_HZ)
    field = field_on_grid(t, d, grid)
    fitted_f, fitted_heading, fitted_amplitude = fit_rotation(field, grid, heading)
    assert abs(np.degrees(angle_difference(fitted_heading, heading))) <= 1.0
    assert abs(fitted_f - f) / f <= 0.005
    assert fitted_amplitude == pytest.approx(amplitude, abs=2 / 255)
    assert np.abs(d).max() <= 1.0


def test_no_phase_jump_when_the_command_changes(firmware):
    host = LockstepHost(firmware)
    host.advance(0.01)
    old, new = (3.0, 0.2), (9.0, 1.3)
    host.request(p.SetRolling(frequency_hz=old[0], heading_rad=old[1], amplitude=1.0))
    host.advance(0.2)
    _, change_end = host.send(p.SetRolling(frequency_hz=new[0], heading_rad=new[1], amplitude=1.0))
    host.advance(0.2)
    t, d = host.duty_samples()
    grid = np.arange(0.05, firmware.time_s, 1 / RATE_HZ)
    field = field_on_grid(t, d, grid)
    # which heading each sample rotates about: the plane the horizontal field lies in
    directions = {h: np.array([np.cos(h), np.sin(h)]) for h in (old[1], new[1])}
    off_plane = {h: np.abs(field[:, 0] * v[1] - field[:, 1] * v[0]) for h, v in directions.items()}
    strong = np.linalg.norm(field[:, :2], axis=1) > 0.2
    switched = np.nonzero((grid > change_end) & strong & (off_plane[new[1]] < off_plane[old[1]]))[0][0]
    heading = np.where(np.arange(len(grid)) >= switched, new[1], old[1])
    d_h = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    phi = np.unwrap(np.arctan2(np.sum(field[:, :2] * d_h, axis=1), field[:, 2]))
    # a continuous phase moves by at most one tick of the faster rotation, plus the angle error of
    # 8-bit duties (up to about 0.35 degrees per sample, so 0.7 between two); a jump is tens of degrees
    steps = np.abs(np.diff(phi))
    assert np.degrees(steps.max()) <= np.degrees(2 * np.pi * new[0] / RATE_HZ) + 0.7
    assert 0 <= grid[switched] - change_end <= 0.005 + 1 / RATE_HZ  # applied within the reply deadline
    window = int(0.15 * RATE_HZ)  # 150 ms of samples on each side of the change
    before, after = slice(switched - window, switched - 10), slice(switched + 10, switched + window)
    assert np.polyfit(grid[before], phi[before], 1)[0] / (2 * np.pi) == pytest.approx(old[0], rel=0.005)
    assert np.polyfit(grid[after], phi[after], 1)[0] / (2 * np.pi) == pytest.approx(new[0], rel=0.005)


def test_every_coil_off_within_the_watchdog_timeout_plus_one_synthesis_period(firmware):
    host = LockstepHost(firmware)
    host.advance(0.01)
    host.request(p.SetRolling(frequency_hz=5.0, heading_rad=0.3, amplitude=0.8))
    host.advance(0.2)
    _, last_frame_end = host.send(p.Heartbeat())
    host.advance(0.8)
    t, d = host.duty_samples()
    on = np.abs(d).max(axis=1) > 0
    held = (t > last_frame_end - 0.1) & (t < last_frame_end + 0.4)
    assert held.any() and on[held].all()
    off_at = t[np.nonzero(on)[0][-1] + 1]  # first sample with every coil off
    assert not on[t >= off_at].any()
    timeout_s = 0.5
    assert timeout_s - 1 / RATE_HZ <= off_at - last_frame_end <= timeout_s + 1 / RATE_HZ
    status = host.statuses()[-1]
    assert status.state == p.State.FAULT and status.fault == p.Fault.WATCHDOG and status.watchdog_trips == 1


def test_static_field_and_stop(firmware):
    host = LockstepHost(firmware)
    host.advance(0.01)
    host.request(p.SetStatic(bx=0.5, by=-0.25, bz=1.0))
    host.advance(0.05)
    t, d = host.duty_samples()
    field = field_on_grid(t, d, np.array([firmware.time_s]))
    np.testing.assert_allclose(field[0], [0.5, -0.25, 1.0], atol=0.5 / 255 + 1e-6)
    host.request(p.Stop())
    host.advance(0.001)
    t, d = host.duty_samples()
    assert not d[-1].any()
