"""Top speed per direction of travel and the feasibility of a path, on models whose answers are known."""

import numpy as np
import pytest

from cellbot.control.feasibility import check_path, check_schedule, fastest_feasible_speed, top_speeds
from cellbot.control.references import circle, line

from .fake_model import AffineModel, HeadingBiasModel

SLOW_Y = np.diag([20.0, 10.0])  # um/s per Hz: 20 um/s along x at 1 Hz, 10 along y


def test_linear_model_tops_out_on_its_velocity_ellipse():
    speeds = top_speeds(AffineModel(SLOW_Y, f_max_hz=1.0), 1.0)
    along = speeds.along(np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [1.0, 1.0]]))
    diagonal = 1 / np.sqrt(0.5 / 20**2 + 0.5 / 10**2)
    # the disk grid is a 72-gon: it loses at most 1 - cos(pi / 72) of the ellipse
    assert along == pytest.approx([20.0, 10.0, 20.0, diagonal], rel=1e-3)
    assert speeds.slowest_um_s == pytest.approx(10.0, rel=1e-3) and speeds.slowest_direction_deg in (
        90.0,
        270.0,
    )


def test_drift_adds_downstream_and_subtracts_upstream():
    speeds = top_speeds(AffineModel(SLOW_Y, offset=[5.0, 0.0], f_max_hz=1.0), 1.0)
    assert speeds.along(np.array([[1.0, 0.0], [-1.0, 0.0]])) == pytest.approx([25.0, 15.0], rel=1e-3)


def test_a_flow_stronger_than_the_cellbot_leaves_no_speed_upstream():
    speeds = top_speeds(AffineModel(SLOW_Y, offset=[30.0, 0.0], f_max_hz=1.0), 1.0)
    assert speeds.along(np.array([[-1.0, 0.0]]))[0] == 0.0


def test_k_sigma_lowers_the_speed_by_the_uncertainty_above_the_noise_floor():
    class UncertainAlongX(AffineModel):
        def disturbance(self, u):
            mean, _ = super().disturbance(u)
            std = np.column_stack([0.5 + np.hypot(*np.asarray(u).T) * 3.0, np.full(len(u), 0.5)])
            return mean, std  # floor 0.5 (at u = 0), 3.5 at |u| = 1 along x

    model = UncertainAlongX(SLOW_Y, f_max_hz=1.0)
    mean_only, confident = top_speeds(model, 1.0, k_sigma=0.0), top_speeds(model, 1.0, k_sigma=2.0)
    x, y = np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]])
    assert mean_only.along(x)[0] == pytest.approx(20.0, rel=1e-3)
    # along x at |u| = 1: uncertainty of the mean sqrt(3.5^2 - 0.5^2); the y axis has only the floor
    assert confident.along(x)[0] < 20.0 - 2 * np.sqrt(3.5**2 - 0.5**2) + 0.5
    assert confident.along(y)[0] == pytest.approx(10.0, rel=1e-3)


def test_a_non_convex_velocity_map_is_reached_by_mixing_commands():
    model = HeadingBiasModel(np.diag([10.0, 10.0]), 5.0, 0.0, [0.0, 0.0], f_max_hz=1.0)
    speeds = top_speeds(model, 1.0)
    assert np.all(speeds.speeds_um_s > 0) and speeds.speeds_um_s.max() > 1.2 * speeds.speeds_um_s.min()


def test_check_path_says_where_direction_and_speeds():
    speeds = top_speeds(AffineModel(SLOW_Y, f_max_hz=1.0), 1.0)
    assert check_path(line((0, 0), (100, 0), 15.0).points_um, 15.0, speeds) is None
    problem = check_path(line((0, 0), (0, 80), 12.0).points_um, 12.0, speeds)
    assert problem.direction_deg == pytest.approx(90.0) and problem.needed_um_s == 12.0
    assert problem.available_um_s == pytest.approx(10.0, rel=1e-3)
    assert (problem.start_arc_um, problem.end_arc_um, problem.fraction_of_path) == pytest.approx(
        (0.0, 80.0, 1.0)
    )
    assert "12.0 um/s along 90 deg from 0 to 80 um" in problem.message()


def test_on_a_circle_only_the_slow_stretches_are_infeasible():
    speeds = top_speeds(AffineModel(SLOW_Y, f_max_hz=1.0), 1.0)
    points = circle(50.0, 15.0).points_um  # counter-clockwise from angle 0: heading up first
    problem = check_path(points, 15.0, speeds)
    assert problem.start_arc_um == 0.0 and 0.2 < problem.fraction_of_path < 0.8
    assert 60.0 <= problem.direction_deg <= 120.0
    fastest = fastest_feasible_speed(points, speeds, margin=0.8)
    assert fastest == pytest.approx(8.0, rel=1e-3) and check_path(points, fastest, speeds) is None


def test_one_schedule_answers_feasible_where_not_the_auto_speed_and_reachable():
    speeds = top_speeds(AffineModel(SLOW_Y, f_max_hz=1.0), 1.0)
    points = circle(50.0, 15.0).points_um
    schedule = check_schedule(points, 15.0, speeds, margin=0.8)
    assert schedule.problem == check_path(points, 15.0, speeds)  # the same answers as the parts
    assert schedule.auto_speed_um_s == fastest_feasible_speed(points, speeds, 0.8)
    assert schedule.reachable and not check_schedule(points, 20.5, speeds).reachable  # faster than any way
    shown = schedule.to_dict()
    assert not shown["feasible"] and shown["problem"]["message"] == schedule.problem.message()
    assert shown["length_um"] == pytest.approx(2 * np.pi * 50.0, rel=1e-3) and shown["f_max_hz"] == 1.0
    assert check_schedule(points, 5.0, speeds).to_dict()["problem"] is None
    with pytest.raises(ValueError, match="no length"):
        check_schedule(np.zeros((3, 2)), 5.0, speeds)


@pytest.mark.parametrize("kwargs, match", [({"f_max_hz": 0.0}, "f_max_hz"), ({"k_sigma": -1.0}, "k_sigma")])
def test_bad_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        top_speeds(AffineModel(SLOW_Y), **{"f_max_hz": 1.0, **kwargs})
