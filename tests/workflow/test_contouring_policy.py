"""A path-following run lasts until the cellbot has followed the whole path (every lap), however slow it is
against the schedule, and stops, saying so, when it makes no progress at all."""

import math

import numpy as np

from cellbot.control import MpcConfig
from cellbot.control.contouring import ContouringController
from cellbot.control.feasibility import fastest_feasible_speed, top_speeds
from cellbot.control.references import circle, lemniscate
from cellbot.workflow.experiment import STALL_S, ContouringPolicy
from cellbot.workflow.session import Observation

from ..control.fake_model import AffineModel

GAIN = np.array([[-1.2, -14.0], [-7.0, 0.8]])  # rotated, flipped, slower along one axis (um/s per Hz)
MODEL = AffineModel(GAIN, offset=[0.4, -0.3], rig="testrig", f_max_hz=1.0)
CONFIG = MpcConfig(rig="testrig", f_max_hz=1.0, dead_time_periods=0)


def _play(policy: ContouringPolicy, plant=MODEL.velocity, limit: int = 5000, seen=lambda k: True):
    """The policy in closed loop on `plant` until its run is over: (periods run, the plans, positions);
    `seen(k)`: whether the camera sees the cellbot in period k."""
    dt, path = CONFIG.dt_s, policy.controller.path
    p, plans, positions, k = path.position(0.0).copy(), [], [], 0
    while k < policy.periods and k < limit:
        positions.append(p.copy())
        found = seen(k)
        position = p.copy() if found else np.full(2, np.nan)
        obs = Observation(k * dt, position, np.zeros(2), found, found, p.copy(), "ROLLING")
        plans.append(policy.command(obs, k))
        p = p + dt * plant(plans[-1].command.control)
        k += 1
        if plans[-1].stop:
            break
    return k, plans, np.array(positions)


def test_an_impossible_schedule_is_followed_to_the_end_of_the_path():
    slowest = fastest_feasible_speed(lemniscate(60.0, 1.0).points_um, top_speeds(MODEL, 1.0), margin=1.0)
    speed = 2.5 * slowest  # beyond what catching up on the faster stretches makes good
    path = lemniscate(60.0, speed)
    policy = ContouringPolicy(ContouringController(CONFIG, MODEL, path))
    scheduled = policy.periods
    k, plans, positions = _play(policy)
    controller = policy.controller
    assert k == policy.periods > 1.2 * scheduled  # slower than the schedule, and on to the end
    assert controller.progress_um >= path.length_um - speed * CONFIG.dt_s
    assert plans[-1].command.is_field_off and not plans[-1].stop
    # at the path's end (the lemniscate's start), within the contour error's goal of 5 um
    assert np.hypot(*(positions[-1] - path.position(0.0))) <= 5.0
    # the logged reference is the schedule's, held at its end once the schedule is over
    assert all(np.allclose(plan.reference_um, path.position(path.duration_s)) for plan in plans[scheduled:])


def test_every_lap_of_a_closed_path_is_followed():
    path = circle(20.0, 3.0)
    policy = ContouringPolicy(ContouringController(CONFIG, MODEL, path, laps=2))
    k, _, _ = _play(policy)
    step = path.speed_um_s * CONFIG.dt_s
    assert 2 * path.length_um - step <= policy.controller.progress_um <= 2 * path.length_um + 2 * step
    assert abs(k - 2 * path.duration_s / CONFIG.dt_s) < 10  # a feasible speed: on schedule


def test_a_cellbot_that_does_not_move_stops_the_run_saying_so():
    policy = ContouringPolicy(ContouringController(CONFIG, MODEL, circle(20.0, 3.0)))
    k, plans, _ = _play(policy, plant=lambda u: np.zeros(2))
    assert plans[-1].stop and "stuck" in plans[-1].stop and plans[-1].command.is_field_off
    assert k < policy.periods + math.ceil(STALL_S / CONFIG.dt_s)  # it did not wait for the schedule's end


def test_a_cellbot_out_of_view_stops_the_run_saying_so():
    policy = ContouringPolicy(ContouringController(CONFIG, MODEL, circle(20.0, 3.0)))
    k, plans, _ = _play(policy, seen=lambda k: k < 30)
    assert plans[-1].stop and "not seen" in plans[-1].stop and "out of view" in plans[-1].stop
    assert all(plan.command.is_field_off for plan in plans[30:])  # no position: no command


def test_on_time_the_run_ends_with_the_schedule_and_does_not_slow_into_the_end():
    slowest = fastest_feasible_speed(lemniscate(60.0, 1.0).points_um, top_speeds(MODEL, 1.0), margin=1.0)
    path = lemniscate(60.0, 0.7 * slowest)
    policy = ContouringPolicy(ContouringController(CONFIG, MODEL, path))
    scheduled = policy.periods
    k, plans, positions = _play(policy)
    assert k <= scheduled + 2
    error = np.hypot(*(positions - np.array([plan.reference_um for plan in plans])).T)
    assert error[-10:].max() <= 1.1 * error[:-10].max()  # the last periods track as the lap did
