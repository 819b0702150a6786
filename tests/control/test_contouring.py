"""Path following: on a plant its model describes, contouring stays on the path when the schedule is
too fast (where tracking cuts across), and tracks like the MPC when it is not."""

import math
from dataclasses import replace

import numpy as np
import pytest

from cellbot.control import MpcConfig, MpcController
from cellbot.control.contouring import ContouringController, ContouringSettings
from cellbot.control.feasibility import fastest_feasible_speed, top_speeds
from cellbot.control.metrics import tracking_metrics
from cellbot.control.references import lemniscate, line

from .fake_model import STRONG_FLOW_LIKE, AffineModel, HeadingBiasModel

GAIN = np.array([[-1.2, -14.0], [-7.0, 0.8]])  # rotated, flipped, slower along one axis (um/s per Hz)
MODEL = AffineModel(GAIN, offset=[0.4, -0.3], rig="testrig", f_max_hz=1.0)
CONFIG = MpcConfig(rig="testrig", f_max_hz=1.0, dead_time_periods=0)


def _run(controller, path, contouring: bool, seed: int = 3, plant=MODEL):
    """Closed loop on the plant the model describes, with Brownian motion; metrics against the schedule."""
    rng = np.random.default_rng(seed)
    dt, n = controller.config.dt_s, controller.config.horizon
    periods = math.ceil(path.duration_s / dt)
    p, positions, references, controls = path.position(0.0).copy(), [], [], []
    for k in range(periods):
        positions.append(p.copy())
        references.append(path.position(k * dt))
        result = controller.step(p) if contouring else controller.step(p, path.horizon(k * dt, dt, n))
        u = result.command.control
        controls.append(u)
        p = p + dt * plant.velocity(u) + rng.normal(scale=math.sqrt(2 * 0.05 * dt), size=2)
    return tracking_metrics(
        np.array(positions), np.array(references), np.array(controls), dt, 10.0, path.speed_um_s
    )


def _slowest_top_speed(shape):
    return fastest_feasible_speed(shape.points_um, top_speeds(MODEL, 1.0), margin=1.0)


def test_too_fast_a_schedule_is_followed_on_the_path_at_the_speed_the_cellbot_has():
    shape = lemniscate(60.0, 1.0)
    speed = 1.4 * _slowest_top_speed(shape)
    path = lemniscate(60.0, speed)
    tracking = _run(MpcController(CONFIG, MODEL), path, contouring=False)
    contouring = _run(ContouringController(CONFIG, MODEL, path), path, contouring=True)
    assert contouring.mean_contour_error_um <= 2.0 and contouring.max_contour_error_um <= 5.0
    assert tracking.max_contour_error_um > 5 * contouring.max_contour_error_um  # tracking cuts across
    assert contouring.progress_rate < 1.0  # the schedule ran ahead


def test_a_feasible_schedule_is_tracked_as_well_as_by_the_mpc():
    shape = lemniscate(60.0, 1.0)
    path = lemniscate(60.0, 0.7 * _slowest_top_speed(shape))
    tracking = _run(MpcController(CONFIG, MODEL), path, contouring=False)
    contouring = _run(ContouringController(CONFIG, MODEL, path), path, contouring=True)
    assert contouring.mean_error_um <= 1.1 * tracking.mean_error_um + 0.05
    assert contouring.progress_rate == pytest.approx(1.0, abs=0.03)


def test_a_disturbance_that_turns_with_the_heading_is_taken_along_the_plan():
    """With the default mode (gp_tabulated) the disturbance is linearised along the planned controls, as
    the tracking MPC's is, and path following on time tracks as well as the MPC; held at one value over
    the horizon (gp_constant) it misleads the plan on a plant whose bias turns twice as fast as the
    heading (the simulator's kind)."""
    plant = HeadingBiasModel(**STRONG_FLOW_LIKE)
    config = MpcConfig(rig="testrig", f_max_hz=5.0, dead_time_periods=0)
    assert config.mode == "gp_tabulated"
    top = fastest_feasible_speed(lemniscate(60.0, 1.0).points_um, top_speeds(plant, 5.0), margin=1.0)
    path = lemniscate(60.0, 0.7 * top)
    along = _run(ContouringController(config, plant, path), path, contouring=True, plant=plant)
    held = _run(
        ContouringController(replace(config, mode="gp_constant"), plant, path),
        path,
        contouring=True,
        plant=plant,
    )
    tracking = _run(MpcController(config, plant), path, contouring=False, plant=plant)
    assert along.mean_error_um <= 1.1 * tracking.mean_error_um  # on time it tracks as the MPC does
    assert along.mean_error_um < 0.2 * held.mean_error_um and along.max_error_um < 0.25 * held.max_error_um


def test_where_the_model_says_it_cannot_keep_up_the_cellbot_is_not_pulled_across_the_path():
    """At 1.4x the slowest top speed on the heading-biased plant: the on-time weights (which track as the
    MPC does) give way before the progress falls behind, where the coming stretch is faster than the
    model's top speed; pulled along the schedule until it lagged, the cellbot cut the lobes (max 3.1 um)."""
    plant = HeadingBiasModel(**STRONG_FLOW_LIKE)
    config = MpcConfig(rig="testrig", f_max_hz=5.0, dead_time_periods=0)
    top = fastest_feasible_speed(lemniscate(60.0, 1.0).points_um, top_speeds(plant, 5.0), margin=1.0)
    path = lemniscate(60.0, 1.4 * top)
    following = _run(ContouringController(config, plant, path), path, contouring=True, plant=plant)
    assert following.mean_contour_error_um <= 0.5 and following.max_contour_error_um <= 2.5
    assert following.mean_error_um > 4.0  # it did fall behind the schedule


def test_progress_stops_at_the_end_of_an_open_path():
    path = line((0.0, 0.0), (20.0, 0.0), 10.0)
    controller = ContouringController(CONFIG, MODEL, path)
    p = np.zeros(2)
    for _ in range(60):
        p = p + CONFIG.dt_s * MODEL.velocity(controller.step(p).command.control)
    assert 20.0 - 1e-3 < controller.progress_um <= 20.0 and np.hypot(*(p - [20.0, 0.0])) < 1.0


def test_a_lost_cellbot_turns_the_field_off_and_holds_the_progress():
    path = lemniscate(60.0, 5.0)
    controller = ContouringController(CONFIG, MODEL, path)
    controller.step(path.position(0.0))
    progress = controller.progress_um
    result = controller.step(np.array([math.nan, 0.0]))
    assert not result.ok and result.command.is_field_off and "not finite" in result.reason
    assert controller.progress_um == progress


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="contour_weight"):
        ContouringSettings(contour_weight=0.0)
    with pytest.raises(ValueError, match="max_progress_ratio"):
        ContouringSettings(max_progress_ratio=0.5)
