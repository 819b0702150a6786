"""The runaway guard: it stops a cellbot leaving its reference against the model, and nothing else."""

import numpy as np
import pytest

from cellbot.control.runaway import RunawayGuard

DT = 0.1


def _run(guard, step, periods=600, seed=0):
    """Feed the guard a walk: step(position, reference, rng) -> (new position, predicted velocity)."""
    rng = np.random.default_rng(seed)
    position, reference = np.zeros(2), np.array([60.0, 0.0])
    for k in range(periods):
        position, predicted = step(position, reference, rng)
        reason = guard.check(position, reference, predicted)
        if reason:
            return k, reason
    return None, ""


def test_moving_away_while_the_model_predicts_approach_trips_after_away_s():
    def mirrored(position, reference, rng):  # the model says "towards", the bot goes the mirrored way
        towards = (reference - position) / np.linalg.norm(reference - position)
        return position - 1.0 * towards, 10.0 * towards

    k, reason = _run(RunawayGuard(distance_um=250.0, away_s=2.0, dt_s=DT), mirrored)
    assert k == pytest.approx(2.0 / DT, abs=1), k
    assert "moved away from the reference for 2.0 s" in reason and "handedness" in reason


def test_farther_than_distance_um_trips_at_once():
    guard = RunawayGuard(distance_um=100.0, away_s=5.0, dt_s=DT)
    assert guard.check(np.array([0.0, 0.0]), np.array([50.0, 0.0]), np.zeros(2)) == ""
    reason = guard.check(np.array([-60.0, 0.0]), np.array([50.0, 0.0]), np.zeros(2))
    assert "110 um from the reference" in reason and "runaway_distance_um = 100" in reason


def test_a_noisy_cellbot_that_follows_its_model_never_trips():
    def following(position, reference, rng):
        towards = reference - position
        predicted = 5.0 * towards / max(np.linalg.norm(towards), 1.0)
        return position + DT * predicted + rng.normal(0.0, 0.7, 2), predicted

    assert _run(RunawayGuard(distance_um=200.0, away_s=3.0, dt_s=DT), following, periods=3000) == (None, "")


def test_drifting_away_with_the_field_off_is_not_a_runaway():
    """The model predicts the drift too (field off): moving away is then what it expects."""

    def drifting(position, reference, rng):
        return position + np.array([-1.0, 0.0]), np.array([-10.0, 0.0])

    assert _run(RunawayGuard(distance_um=1000.0, away_s=1.0, dt_s=DT), drifting, periods=300) == (None, "")


def test_a_lost_cellbot_restarts_the_count():
    guard = RunawayGuard(distance_um=500.0, away_s=0.3, dt_s=DT)
    reference, towards = np.array([100.0, 0.0]), np.array([10.0, 0.0])
    for x in (0.0, -1.0, -2.0):
        assert guard.check(np.array([x, 0.0]), reference, towards) == ""
        assert guard.check(None, reference, towards) == ""
    assert guard.check(np.array([-3.0, 0.0]), reference, towards) == ""
