"""The tracker and calibration on the simulator's own microscope frames (sim/camera.py)."""

import dataclasses
import math

import numpy as np
import pytest

from cellbot.rig import CalibrationSettings, VisionSettings
from cellbot.vision import CellbotTracker, PixelToStage

scenario_module = pytest.importorskip("cellbot.sim.scenario")
camera_module = pytest.importorskip("cellbot.sim.camera")


def calibration_for(camera) -> PixelToStage:
    """What a lab writes into [calibration] for this camera (the sim rotates stage -> image)."""
    return PixelToStage.from_settings(
        CalibrationSettings(
            um_per_px=camera.um_per_px,
            flip_y=True,
            rotation_deg=-math.degrees(camera.stage_to_image_rotation_rad),
            origin_px=[camera.stage_origin_x_px, camera.stage_origin_y_px],
        )
    )


@pytest.mark.parametrize("rotation_rad", [0.0, 0.4])
def test_tracks_the_simulated_robot_to_a_fraction_of_a_micrometre(rotation_rad):
    scenario = scenario_module.load_default()
    camera = dataclasses.replace(scenario.camera, stage_to_image_rotation_rad=rotation_rad)
    renderer = camera_module.MicroscopeRenderer(dataclasses.replace(scenario, camera=camera), seed=5)
    tracker, calibration = CellbotTracker.from_settings(VisionSettings()), calibration_for(camera)
    errors = []
    for i in range(15):
        truth_um = np.array([-60.0 + 2.3 * i, 40.0 - 1.7 * i])  # 2.9 um per frame: a fast robot at 10 fps
        track = tracker.update(renderer.render(truth_um))
        assert track.found and track.searched == ("full" if i == 0 else "roi")
        errors.append(np.hypot(*(calibration.transform((track.x_px, track.y_px)) - truth_um)))
    assert max(errors) < 0.2  # um; 0.345 um per pixel
    assert np.mean(errors) < 0.1


def test_roi_frames_of_the_simulator_give_sensor_coordinates():
    scenario = scenario_module.load_default()
    renderer = camera_module.MicroscopeRenderer(scenario, seed=2)
    truth_px = renderer.stage_to_pixel((30.0, 20.0))
    x0, y0 = int(truth_px[0]) - 100, int(truth_px[1]) - 80
    track = CellbotTracker.from_settings(VisionSettings()).update(
        renderer.render((30.0, 20.0), (x0, y0, 300, 200)), x0, y0
    )
    assert track.found and np.hypot(track.x_px - truth_px[0], track.y_px - truth_px[1]) < 0.5
