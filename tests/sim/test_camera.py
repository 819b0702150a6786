"""Microscope renderer: geometry, a plain detector finds the robot, noise, ROI, drops, bad input."""

from dataclasses import replace

import cv2
import numpy as np
import pytest

from cellbot.sim.camera import MicroscopeRenderer
from cellbot.sim.scenario import Scenario

SMALL = dict(width_px=640, height_px=512, stage_origin_x_px=320.0, stage_origin_y_px=256.0)


def scenario(**camera) -> Scenario:
    base = Scenario()
    return replace(base, camera=replace(base.camera, **camera))


def clean(**camera) -> Scenario:
    """No noise and no clutter (debris, empty cells) unless asked for."""
    return scenario(
        **{
            "shot_noise": False,
            "read_noise_levels": 0.0,
            "debris_count": 0,
            "distractor_cell_count": 0,
            **camera,
        }
    )


def detect_robot(frame: np.ndarray, near_px, half: int = 30) -> np.ndarray:
    """Threshold + moments in a window around a guess, as a plain tracker would."""
    x0, y0 = (int(round(v)) - half for v in near_px)
    window = frame[y0 : y0 + 2 * half, x0 : x0 + 2 * half].astype(np.float32)
    background = np.median(window)
    mask = (window < 0.5 * (background + window.min())).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask)
    robot = (labels == 1 + np.argmax(stats[1:, cv2.CC_STAT_AREA])).astype(np.float32)
    m = cv2.moments(robot, binaryImage=True)
    return np.array([x0 + m["m10"] / m["m00"], y0 + m["m01"] / m["m00"]])


def test_stage_and_pixel_frames_invert_each_other_with_y_down_and_the_pixel_scale():
    renderer = MicroscopeRenderer(clean(**SMALL, stage_to_image_rotation_rad=0.4))
    points = np.random.default_rng(0).uniform(-50, 50, (20, 2))
    np.testing.assert_allclose(renderer.pixel_to_stage(renderer.stage_to_pixel(points)), points, atol=1e-9)
    straight = MicroscopeRenderer(clean(**SMALL, um_per_px=0.5))
    np.testing.assert_allclose(straight.stage_to_pixel([0.0, 0.0]), [320.0, 256.0])
    np.testing.assert_allclose(
        straight.stage_to_pixel([10.0, 5.0]), [340.0, 246.0]
    )  # stage y up = image y down


@pytest.mark.parametrize("rotation_rad", [0.0, 0.7])
def test_a_plain_detector_finds_the_robot_within_half_a_pixel_on_clean_frames(rotation_rad):
    renderer = MicroscopeRenderer(clean(**SMALL, stage_to_image_rotation_rad=rotation_rad))
    for position_um in np.random.default_rng(1).uniform(-60, 60, (12, 2)):
        truth = renderer.stage_to_pixel(position_um)
        found = detect_robot(renderer.render(position_um), truth)
        assert np.linalg.norm(found - truth) < 0.5


def test_a_plain_detector_finds_the_robot_within_1_5_px_at_the_default_noise():
    renderer = MicroscopeRenderer(Scenario(), seed=3)  # full default frame: 2448 x 2048, noise, debris
    errors = []
    for position_um in np.random.default_rng(2).uniform(-200, 200, (12, 2)):
        truth = renderer.stage_to_pixel(position_um)
        roi = (int(truth[0]) - 64, int(truth[1]) - 64, 128, 128)
        frame = renderer.render(position_um, roi=roi)
        errors.append(np.linalg.norm(detect_robot(frame, truth - roi[:2]) + roi[:2] - truth))
    assert max(errors) < 1.5
    assert np.mean(errors) > 0.0


def test_the_frame_has_the_configured_size_type_and_a_roi_is_that_crop_of_it():
    renderer = MicroscopeRenderer(clean(**SMALL))
    full = renderer.render([12.0, -7.0])
    assert full.shape == (512, 640) and full.dtype == np.uint8
    roi = (300, 200, 96, 80)
    crop = renderer.render([12.0, -7.0], roi=roi)
    assert crop.shape == (80, 96)
    np.testing.assert_array_equal(crop, full[200:280, 300:396])


def test_the_default_frame_is_the_lab_camera_size():
    assert MicroscopeRenderer(Scenario()).render([0.0, 0.0]).shape == (2048, 2448)


def test_the_cell_shows_a_bright_halo_around_a_darker_inside_with_the_dark_robot():
    s = clean(
        **SMALL, gradient_x=0.0, gradient_y=0.0, vignetting=0.0, robot_offset_x_um=0.0, robot_offset_y_um=0.0
    )
    frame = MicroscopeRenderer(s).render([0.0, 0.0]).astype(float)
    level, radius_px = s.camera.background_level, s.camera.cell_diameter_um / 2 / s.camera.um_per_px
    row = frame[256, 320:]
    assert row[0] < 0.6 * level  # the robot
    assert 0.6 * level < row[int(radius_px * 0.6)] < 0.95 * level  # inside the cell
    assert row[int(round(radius_px))] > 1.1 * level  # the halo
    assert abs(row[-1] - level) <= 1


def test_noise_has_the_shot_and_read_noise_std():
    s = scenario(
        **SMALL, debris_count=0, distractor_cell_count=0, gradient_x=0.0, gradient_y=0.0, vignetting=0.0
    )
    frame = MicroscopeRenderer(s).render([100.0, 80.0], roi=(0, 300, 200, 200)).astype(float)
    expected = np.sqrt(
        s.camera.background_level / s.camera.electrons_per_level + s.camera.read_noise_levels**2
    )
    assert frame.std() == pytest.approx(expected, rel=0.05)
    assert frame.mean() == pytest.approx(s.camera.background_level, abs=0.2)


def test_the_illumination_gradient_and_vignetting_shape_the_background():
    s = clean(**SMALL, gradient_x=0.2, gradient_y=0.0, vignetting=0.3)
    frame = MicroscopeRenderer(s).render([500.0, 500.0]).astype(float)  # robot out of view
    assert frame[:, -20:].mean() > frame[:, :20].mean() * 1.25
    assert frame[256, 320] > frame[0, 320] > frame[0, 0] * 0.9


def test_debris_and_distractor_cells_appear_only_when_asked():
    plain = clean(**SMALL, gradient_x=0.0, gradient_y=0.0, vignetting=0.0)
    empty = MicroscopeRenderer(plain).render([500.0, 500.0])
    assert empty.min() == empty.max()
    cluttered = replace(plain, camera=replace(plain.camera, debris_count=30, distractor_cell_count=3))
    frame = MicroscopeRenderer(cluttered).render([500.0, 500.0])
    assert (
        frame.min() < plain.camera.background_level - 10 and frame.max() > plain.camera.background_level + 10
    )


def test_frames_drop_at_the_configured_rate_and_are_reproducible_under_a_seed():
    s = scenario(**SMALL, drop_probability=0.3)
    renderers = [MicroscopeRenderer(s, seed=7), MicroscopeRenderer(s, seed=7)]
    runs = [[r.render([0.0, 0.0], roi=(300, 240, 40, 30)) for _ in range(400)] for r in renderers]
    dropped = [frame is None for frame in runs[0]]
    assert dropped == [frame is None for frame in runs[1]]
    assert 0.3 * 400 - 4 * np.sqrt(400 * 0.21) < sum(dropped) < 0.3 * 400 + 4 * np.sqrt(400 * 0.21)
    kept = [(a, b) for a, b in zip(*runs) if a is not None]
    assert all(np.array_equal(a, b) for a, b in kept)
    assert not np.array_equal(kept[0][0], kept[1][0])  # fresh noise every frame


@pytest.mark.parametrize("roi", [(-1, 0, 10, 10), (630, 0, 20, 10), (0, 0, 0, 10), (0, 505, 10, 10)])
def test_a_roi_outside_the_frame_is_refused(roi):
    with pytest.raises(ValueError, match="not inside the 640 x 512 frame"):
        MicroscopeRenderer(clean(**SMALL)).render([0.0, 0.0], roi=roi)


def test_tracking_window_frames_get_noise_independent_of_each_other_and_of_the_full_frame_path():
    """A window's noise is cut from a field drawn once: two frames of the same scene must not share it,
    and its std is the same as a full frame's, whose noise is drawn for it alone."""
    s = scenario(debris_count=0, distractor_cell_count=0, gradient_x=0.0, gradient_y=0.0, vignetting=0.0)
    renderer = MicroscopeRenderer(s, seed=5)
    roi = (100, 100, 256, 256)
    frames = [renderer.render([900.0, 900.0], roi=roi).astype(float) for _ in range(3)]  # robot out of view
    residuals = [f - f.mean() for f in frames]
    for a, b in [(0, 1), (1, 2), (0, 2)]:
        assert abs(np.corrcoef(residuals[a].ravel(), residuals[b].ravel())[0, 1]) < 0.02
    full = renderer.render([900.0, 900.0]).astype(float)[100:356, 100:356]
    assert frames[0].std() == pytest.approx(full.std(), rel=0.05)


def test_the_robot_is_drawn_within_a_32nd_of_a_pixel_of_where_it_is():
    renderer = MicroscopeRenderer(clean(**SMALL, robot_offset_x_um=0.0, robot_offset_y_um=0.0))
    base = renderer.render([0.0, 0.0]).astype(float)
    steps = []
    for shift_px in (0.02, 0.05, 0.25):  # a shift under half a step draws the same; one over it moves
        moved = renderer.render([shift_px * renderer.camera.um_per_px, 0.0]).astype(float)
        steps.append(np.abs(moved - base).sum())
    assert steps[0] == 0.0 and steps[1] > 0.0 and steps[2] > steps[1]
