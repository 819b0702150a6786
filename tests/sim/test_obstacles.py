"""Obstacle cells in a scenario: checked at load, solid for the physics (contacts counted), drawn by the camera."""

from dataclasses import replace

import numpy as np
import pytest

from cellbot.sim import scenario as sc
from cellbot.sim.camera import MicroscopeRenderer
from cellbot.sim.physics import CellbotPhysics

from .test_physics import drive, ideal

CELL_RADIUS_UM = sc.CameraParams().cell_diameter_um / 2


def with_obstacles(base, x, y, r):
    return replace(base, obstacles=sc.ObstacleParams(x_um=list(x), y_um=list(y), radius_um=list(r)))


def _travel(scenario, seconds=6.0):
    physics = CellbotPhysics(scenario)
    for k in range(round(seconds / 0.1)):
        drive(physics, 0.1 * k, 0.1 * (k + 1), 3.0, 0.0)
    return physics


def test_scenario_obstacles_round_trip_through_toml():
    scenario = with_obstacles(sc.Scenario(), [40.0, -30.0], [5.0, 60.0], [10.0, 4.0])
    assert sc.loads(scenario.to_toml()) == scenario


@pytest.mark.parametrize(
    "table, match",
    [
        ({"x_um": [1.0, 2.0], "y_um": [50.0], "radius_um": [3.0]}, "one of each per obstacle"),
        ({"x_um": [40.0], "y_um": [0.0], "radius_um": [-3.0]}, "radius_um"),
        ({"x_um": [float("nan")], "y_um": [0.0], "radius_um": [3.0]}, "not finite"),
        ({"x_um": [3.0], "y_um": [0.0], "radius_um": [5.0]}, "overlaps the cellbot's start"),
    ],
)
def test_bad_obstacles_are_one_line_errors(table, match):
    with pytest.raises(sc.ScenarioError, match=match) as error:
        sc.from_dict({"version": 1, "obstacles": table}, "obst.toml")
    assert "\n" not in str(error.value) and "obst.toml [obstacles]" in str(error.value)


def test_an_obstacle_in_the_way_stops_the_cellbot_at_its_edge_and_counts_one_contact():
    free = _travel(ideal())
    direction = free.position_um / np.hypot(*free.position_um)  # about 3 Hz x 4.8 um = 14 um/s for 6 s
    offset = np.array([sc.CameraParams().robot_offset_x_um, sc.CameraParams().robot_offset_y_um])
    center = 40.0 * direction - offset  # head-on to the carrying cell's centre
    blocked = _travel(with_obstacles(ideal(), [center[0]], [center[1]], [10.0]))
    gap = np.hypot(*(blocked.position_um - offset - center)) - 10.0 - CELL_RADIUS_UM
    assert free.contacts == 0 and blocked.contacts == 1
    assert 0.0 <= gap < 0.02  # at the edge to within a sub-step's travel (14 um/s x 1 ms), never inside
    assert np.hypot(*blocked.position_um) == pytest.approx(40.0 - 10.0 - CELL_RADIUS_UM, abs=0.02)  # stopped


def test_an_obstacle_off_the_way_changes_nothing():
    free = _travel(ideal())
    side = 40.0 * np.array([-free.position_um[1], free.position_um[0]]) / np.hypot(*free.position_um)
    passed = _travel(with_obstacles(ideal(), [side[0]], [side[1]], [10.0]))
    assert passed.contacts == 0 and np.array_equal(passed.position_um, free.position_um)


def test_the_camera_draws_each_obstacle_where_the_physics_has_it():
    base = sc.Scenario()
    camera = replace(
        base.camera,
        width_px=400,
        height_px=400,
        stage_origin_x_px=200.0,
        stage_origin_y_px=200.0,
        debris_count=0,
        distractor_cell_count=0,
        shot_noise=False,
        read_noise_levels=0.0,
    )
    plain = replace(base, camera=camera)
    renderer = MicroscopeRenderer(with_obstacles(plain, [-40.0], [30.0], [12.0]))
    without = MicroscopeRenderer(plain).render(np.array([0.0, 0.0])).astype(int)
    image = renderer.render(np.array([0.0, 0.0])).astype(int)
    x, y = renderer.stage_to_pixel((-40.0, 30.0)).round().astype(int)
    assert image[y, x] < without[y, x] - 10  # the darker interior of a cell
    edge = int(round(12.0 / camera.um_per_px))
    assert image[y, x + edge] > without[y, x + edge] + 10  # its bright halo at the radius
    far = np.zeros(image.shape, bool)
    far[:, :60] = True  # nothing drawn far from both the obstacle and the cellbot
    assert np.array_equal(
        image[far & (np.abs(np.arange(400) - y)[:, None] > 60)],
        without[far & (np.abs(np.arange(400) - y)[:, None] > 60)],
    )
