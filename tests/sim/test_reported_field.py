"""Driver bring-up: the simulated cellbot follows the field a real driver reports (cellbot sim --follow-driver)."""

import numpy as np
import pytest

from cellbot.sim import scenario as scenarios
from cellbot.sim.physics.reference_field import reference_duties
from cellbot.sim.reported_field import ReportedField
from cellbot.sim.rig import SimulatedRig


def test_the_field_is_off_until_the_driver_reports_active_and_then_is_the_reported_rolling_field():
    backend = ReportedField(rate_hz=1000.0)
    _, duties = backend.advance_to(0.1)
    assert len(duties) == 100 and not duties.any()
    backend.report(True, 2.0, 0.7, 0.8)
    t, duties = backend.advance_to(0.6)
    expected = reference_duties(t - 0.1, 2.0, 0.7, 0.8)  # the phase counts from the report's first sample
    np.testing.assert_allclose(duties, expected, atol=1e-12)
    backend.report(False, 2.0, 0.7, 0.8)  # IDLE or FAULT: off
    assert not backend.advance_to(0.7)[1].any()
    backend.report(True, float("nan"), 0.0, 1.0)  # a report that makes no sense: off
    assert not backend.advance_to(0.8)[1].any()


def test_the_phase_is_continuous_across_a_change_of_command():
    backend = ReportedField(rate_hz=1000.0)
    backend.report(True, 3.0, 0.0, 1.0)
    t1, d1 = backend.advance_to(0.25)
    backend.report(True, 3.0, 1.2, 1.0)  # a new heading: the field turns, it does not jump in phase
    t2, d2 = backend.advance_to(0.5)
    phase_1 = np.arctan2(np.hypot(d1[-1, 0], d1[-1, 2]), d1[-1, 4])
    phase_2 = np.arctan2(np.hypot(d2[0, 0], d2[0, 2]), d2[0, 4])
    assert abs(phase_2 - phase_1) == pytest.approx(2 * np.pi * 3.0 * (t2[0] - t1[-1]), abs=1e-9)


def test_the_simulated_cellbot_rolls_where_the_reported_field_points_it():
    scenario = scenarios.load_default()
    rig = SimulatedRig.following_driver(scenario, seed=1)
    start = rig.position_um.copy()
    rig.backend.report(True, 3.0, 0.0, 1.0)
    rig.step(2.0)
    moved = rig.position_um - start
    assert np.linalg.norm(moved) > 10.0  # it rolls...
    rig2 = SimulatedRig.following_driver(scenario, seed=1)
    rig2.backend.report(True, 3.0, np.pi, 1.0)
    rig2.step(2.0)
    assert (
        np.dot(moved, rig2.position_um - start) < 0
    )  # ...and the opposite heading rolls it back the other way


def test_follow_driver_needs_the_bus_and_no_simulated_firmware(capsys):
    from cellbot.cli import main

    assert main(["sim", "--follow-driver", "--bus", "off"]) == 2
    assert main(["sim", "--follow-driver", "--firmware", "avr"]) == 2
    assert "--follow-driver follows a real driver over the bus" in capsys.readouterr().err
