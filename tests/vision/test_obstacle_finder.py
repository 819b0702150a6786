"""Obstacles from the image: the other cells in a frame are found where they are, at about their size,
the tracked cellbot left out; on synthetic frames and on the simulator's camera."""

from dataclasses import replace

import numpy as np
import pytest

from cellbot.sim import scenario as sc
from cellbot.sim.camera import MicroscopeRenderer
from cellbot.vision import PixelToStage
from cellbot.vision.obstacles import ObstacleFinder
from cellbot.vision.synthetic import microscope_frame

UM_PER_PX = 0.345
POSITION_TOLERANCE_UM = 3.0
RADIUS_TOLERANCE = 0.3


def _nearest(seen, x_um, y_um):
    return min(seen, key=lambda o: np.hypot(o.x_um - x_um, o.y_um - y_um))


def _assert_found(seen, truth):
    for x_um, y_um, radius_um in truth:
        hit = _nearest(seen, x_um, y_um)
        assert np.hypot(hit.x_um - x_um, hit.y_um - y_um) < POSITION_TOLERANCE_UM, (x_um, y_um)
        assert hit.radius_um == pytest.approx(radius_um, rel=RADIUS_TOLERANCE), (x_um, y_um)


def test_cells_in_a_synthetic_frame_are_found_and_the_cellbot_is_left_out():
    calibration = PixelToStage(um_per_px=UM_PER_PX, origin_px=(400.0, 300.0))
    cells_px = ((150.0, 120.0, 20.0), (600.0, 420.0, 30.0), (560.0, 150.0, 14.0))
    robot_px = (380.0, 320.0)
    frame = microscope_frame((600, 800), robot_px, debris=0, seed=3, obstacles_px=cells_px)
    cellbot_um = calibration.transform(robot_px)
    seen = ObstacleFinder(calibration).find(frame, cellbot_um=cellbot_um, cellbot_radius_um=10.0)
    truth = [(*calibration.transform((x, y)), r * UM_PER_PX) for x, y, r in cells_px]
    _assert_found(seen, truth)
    assert all(np.hypot(o.x_um - cellbot_um[0], o.y_um - cellbot_um[1]) > 10.0 for o in seen)


def test_a_window_of_the_sensor_gives_sensor_positions():
    calibration = PixelToStage(um_per_px=UM_PER_PX, origin_px=(400.0, 300.0))
    frame = microscope_frame(
        (600, 800), (380.0, 320.0), debris=0, seed=3, obstacles_px=((600.0, 420.0, 30.0),)
    )
    finder = ObstacleFinder(calibration)
    whole = _nearest(finder.find(frame), *calibration.transform((600.0, 420.0)))
    window = _nearest(finder.find(frame[300:, 400:], roi_x=400, roi_y=300), whole.x_um, whole.y_um)
    assert np.hypot(window.x_um - whole.x_um, window.y_um - whole.y_um) < 0.5


def test_the_simulated_cameras_obstacle_cells_are_found_within_a_few_um_and_30_percent():
    cells = [(60.0, 20.0, 8.0), (-90.0, 40.0, 5.0), (30.0, -110.0, 12.0), (120.0, 95.0, 4.0)]
    scenario = sc.with_obstacle_cells(sc.load_default(), cells)  # debris and empty cells as the lab has
    renderer = MicroscopeRenderer(scenario)
    c = scenario.camera
    calibration = PixelToStage(um_per_px=c.um_per_px, origin_px=(c.stage_origin_x_px, c.stage_origin_y_px))
    robot_um = (scenario.physics.start_x_um, scenario.physics.start_y_um)
    seen = ObstacleFinder(calibration).find(
        renderer.render(robot_um), cellbot_um=robot_um, cellbot_radius_um=10.0
    )
    _assert_found(seen, cells)
    assert all(np.hypot(o.x_um - robot_um[0], o.y_um - robot_um[1]) > 10.0 for o in seen)
    assert len(seen) <= len(cells) + c.distractor_cell_count + c.debris_count  # nothing out of nowhere


def test_a_murky_camera_still_finds_them():
    base = sc.load_default()
    camera = replace(base.camera, background_level=110.0, vignetting=0.2, gradient_x=0.15, blur_sigma_px=2.5)
    cells = [(60.0, 20.0, 8.0), (-150.0, -60.0, 6.0)]
    scenario = sc.with_obstacle_cells(replace(base, camera=camera), cells)
    calibration = PixelToStage(
        um_per_px=camera.um_per_px, origin_px=(camera.stage_origin_x_px, camera.stage_origin_y_px)
    )
    _assert_found(ObstacleFinder(calibration).find(MicroscopeRenderer(scenario).render((0.0, 0.0))), cells)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"min_radius_um": 40.0}, "min_radius_um"),
        ({"contrast": 0.0}, "contrast"),
        ({"downscale": 0}, "downscale"),
    ],
)
def test_bad_settings_are_refused_by_the_rig_files_rules(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ObstacleFinder(PixelToStage(), **kwargs)
