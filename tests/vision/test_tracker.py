"""The tracker: full-frame acquisition, ROI tracking, lost frames, re-acquisition, sensor coordinates."""

import dataclasses

import numpy as np
import pytest

from cellbot.dashboard.frame_stream import candidates
from cellbot.rig import VisionSettings
from cellbot.sim.camera import MicroscopeRenderer
from cellbot.sim.scenario import load_default, with_obstacle_cells
from cellbot.vision import CellbotTracker, DarkBlobDetector
from cellbot.vision.synthetic import clean_disc, microscope_frame

SHAPE = (768, 1024)


def tracker(**kwargs) -> CellbotTracker:
    return CellbotTracker.from_settings(VisionSettings(**kwargs))


def test_acquires_on_a_full_lab_size_frame_then_tracks_in_the_roi():
    frame = microscope_frame((2048, 2448), (1500.4, 700.8), seed=1)
    tr = tracker()
    first, second = tr.update(frame), tr.update(frame)
    assert first.found and first.searched == "full" and first.lost_frames == 0
    assert np.hypot(first.x_px - 1500.4, first.y_px - 700.8) < 0.3
    assert second.searched == "roi" and (second.x_px, second.y_px) == pytest.approx((first.x_px, first.y_px))
    assert 0.5 < first.quality <= 1


@pytest.mark.parametrize("seed", range(5))
def test_finds_the_robot_among_debris_and_empty_cells(seed):
    rng = np.random.default_rng(seed)
    xy = rng.uniform([100, 100], [SHAPE[1] - 100, SHAPE[0] - 100])
    track = tracker().update(microscope_frame(SHAPE, tuple(xy), debris=80, seed=seed))
    assert track.found and np.hypot(track.x_px - xy[0], track.y_px - xy[1]) < 0.5


def test_follows_a_moving_robot_frame_by_frame():
    tr = tracker()
    for i in range(12):
        xy = (300.0 + 6.3 * i, 400.0 - 4.1 * i)  # 7.5 px per frame, as a fast robot at 10 fps
        track = tr.update(microscope_frame(SHAPE, xy, seed=4))
        assert track.found and np.hypot(track.x_px - xy[0], track.y_px - xy[1]) < 0.5
        assert track.searched == ("full" if i == 0 else "roi")


def test_tracking_keeps_the_blob_closest_to_the_last_position():
    tr = tracker(roi_px=256)
    for i in range(5):
        image = np.minimum(
            clean_disc(SHAPE, 400 + 3 * i, 300, 5), clean_disc(SHAPE, 480 - 3 * i, 300, 5, level=20)
        )
        track = tr.update(image)
        if i == 0:
            assert track.x_px == pytest.approx(480, abs=0.1)  # acquisition takes the darker one
        else:
            assert track.x_px == pytest.approx(
                480 - 3 * i, abs=0.1
            )  # then follows it, though the other nears


def test_lost_frames_count_up_and_the_full_frame_is_searched_again():
    tr = tracker(reacquire_after_frames=2)
    assert tr.update(clean_disc(SHAPE, 200, 200, 5)).found
    empty = np.full(SHAPE, 200, np.uint8)
    misses = [tr.update(empty) for _ in range(4)]
    assert [m.lost_frames for m in misses] == [1, 2, 3, 4]
    assert [m.searched for m in misses] == ["roi", "roi", "full", "full"]
    assert not any(m.found for m in misses)
    back = tr.update(clean_disc(SHAPE, 800, 600, 5))  # far outside the old ROI
    assert back.found and back.lost_frames == 0 and back.x_px == pytest.approx(800, abs=0.1)


def test_a_robot_outside_the_roi_is_not_found_until_reacquisition():
    tr = tracker(reacquire_after_frames=1)
    tr.update(clean_disc(SHAPE, 200, 200, 5))
    far = clean_disc(SHAPE, 800, 600, 5)
    assert not tr.update(far).found
    assert tr.update(far).found


def test_blob_clipped_by_the_roi_is_measured_again_in_a_window_centred_on_it():
    tr = tracker(roi_px=64)
    tr.update(clean_disc(SHAPE, 300, 300, 6))
    moved = tr.update(clean_disc(SHAPE, 330.4, 300.2, 6))  # now across the window's right edge
    assert (
        moved.found
        and moved.x_px == pytest.approx(330.4, abs=0.1)
        and moved.y_px == pytest.approx(300.2, abs=0.1)
    )


def test_frames_that_are_a_sensor_region_give_sensor_coordinates():
    tr = tracker()
    region = clean_disc((200, 300), 120.25, 80.5, 5)
    first, second = tr.update(region, roi_x=1000, roi_y=500), tr.update(region, roi_x=1000, roi_y=500)
    for track in (first, second):
        assert (track.x_px, track.y_px) == pytest.approx((1120.25, 580.5), abs=0.1)


def test_noise_alone_is_not_a_robot():
    rng = np.random.default_rng(0)
    noisy = np.clip(rng.normal(165, 4, SHAPE), 0, 255).astype(np.uint8)
    assert not tracker().update(noisy).found


def test_bad_frames_and_parameters_are_refused():
    with pytest.raises(ValueError, match="2-D uint8"):
        tracker().update(np.zeros(SHAPE, np.float32))
    with pytest.raises(ValueError):
        CellbotTracker(DarkBlobDetector(), roi_px=8)


def two_objects(a_x: float, b_x: float) -> np.ndarray:
    """Two cellbot-like discs on one row; the one at a_x is darker (acquisition's choice)."""
    return np.minimum(clean_disc(SHAPE, a_x, 300, 5, level=20), clean_disc(SHAPE, b_x, 300, 5, level=70))


def test_a_pick_switches_to_the_blob_nearest_the_pixel_and_tracking_follows_it():
    tr = tracker()
    assert tr.update(two_objects(300, 700)).x_px == pytest.approx(300, abs=0.1)
    picked = tr.pick(two_objects(300, 700), 690.0, 310.0)
    assert picked.found and picked.searched == "pick" and picked.x_px == pytest.approx(700, abs=0.1)
    for i in range(1, 6):
        track = tr.update(two_objects(300 + 4 * i, 700 - 4 * i))
        assert track.searched == "roi" and track.x_px == pytest.approx(700 - 4 * i, abs=0.1)


def test_a_pick_on_empty_background_leaves_tracking_unchanged():
    tr = tracker(roi_px=64)
    tr.update(two_objects(300, 700))
    assert tr.pick(two_objects(300, 700), 500.0, 600.0) is None
    assert tr.update(two_objects(302, 700)).x_px == pytest.approx(302, abs=0.1)
    with pytest.raises(ValueError, match="finite"):
        tr.pick(two_objects(300, 700), float("nan"), 3.0)


def test_a_faint_lens_where_two_empty_cells_overlap_does_not_keep_the_track():
    """Two overlapping empty cells darken their common part into a faint blob; the cellbot rolls over
    it. Taking the blob nearest the last position left the track there for good (20 px behind, 'found'
    all the while, in a campaign's circular training); the best blob near it is the cellbot again."""
    base = load_default()
    camera = dataclasses.replace(base.camera, distractor_cell_count=0, debris_count=0, blur_sigma_px=2.2)
    cells = [(30.0, -4.0, 8.0), (30.0, 5.0, 8.0)]  # (x, y, radius) um: overlapping by 7 um
    renderer = MicroscopeRenderer(
        with_obstacle_cells(dataclasses.replace(base, camera=camera), cells), seed=3
    )
    tr = tracker()
    errors = []
    for i in range(30):
        robot_um = (10.0 + 2.3 * i, 2.0)  # 6.7 px a frame, over the lens from about frame 5 to 12
        track = tr.update(renderer.render(robot_um))
        x_px, y_px = renderer.stage_to_pixel(robot_um)
        errors.append(np.hypot(track.x_px - x_px, track.y_px - y_px) if track.found else np.inf)
    assert max(errors[:5]) < 0.5  # before: the robot alone
    assert max(errors[14:]) < 0.5  # after: on the robot again, not left on the lens


@pytest.mark.parametrize("seed", range(4))
def test_acquisition_finds_the_cellbot_in_a_frame_darkened_towards_a_corner(seed):
    """A lamp's gradient and vignetting (a drawn campaign camera's) darken a corner by a quarter; against
    the frame's mean alone, its noise outranked the cellbot in the coarse pass and acquisition failed for
    seconds on end. Against the local mean the cellbot is the one candidate."""
    base = load_default()
    camera = dataclasses.replace(
        base.camera,
        gradient_x=-0.137,
        gradient_y=-0.096,
        vignetting=0.106,
        blur_sigma_px=2.36,
        read_noise_levels=2.35,
        robot_contrast=-0.40,
        background_level=180.0,
        debris_count=42,
        drop_probability=0.0,
    )
    renderer = MicroscopeRenderer(dataclasses.replace(base, camera=camera), seed=seed)
    robot_um = (7.0, 7.0)
    frame = renderer.render(robot_um)
    tr = tracker()
    track = tr.update(frame)
    x_px, y_px = renderer.stage_to_pixel(robot_um)
    assert track.found and track.searched == "full"
    assert np.hypot(track.x_px - x_px, track.y_px - y_px) < 0.5
    # the dashboard's list to pick from, by the same rule
    best = candidates(frame, tr.detector, local_mean_px=tr.roi_px)[0]
    assert np.hypot(best["x_px"] - x_px, best["y_px"] - y_px) < 4.0
