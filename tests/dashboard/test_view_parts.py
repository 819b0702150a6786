"""The pure parts behind the page: live state, frame encoding and mask preview, path player, video."""

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cellbot.bus.messages import (
    Detection,
    FirmwareStatus,
    JobStatus,
    NodeHeartbeat,
    ReferencePoint,
    RobotState,
    SupervisorStatus,
)
from cellbot.control.references import line
from cellbot.dashboard.frame_stream import FrameEncoder, Window, candidates, mask_preview
from cellbot.dashboard.live_state import LiveState, StageToPixel
from cellbot.dashboard.path_player import PathPlayer, shape_path
from cellbot.dashboard.session_video import SessionVideo
from cellbot.vision.blobs import DarkBlobDetector
from cellbot.vision.calibration import PixelToStage

CALIBRATION = PixelToStage(um_per_px=0.5, rotation_rad=0.3, flip_y=True, origin_px=(320.0, 240.0))


def frame_with_discs(centers, shape=(480, 640), radius=6):
    pixels = np.full(shape, 200, np.uint8)
    for x, y in centers:
        cv2.circle(pixels, (x, y), radius, 40, -1)
    return pixels


@settings(max_examples=50, database=None)
@given(
    st.floats(-1e4, 1e4),
    st.floats(-1e4, 1e4),
    st.floats(0.05, 5),
    st.floats(-math.pi, math.pi),
    st.booleans(),
)
def test_stage_to_pixel_inverts_the_calibration(x_px, y_px, um_per_px, rotation, flip):
    calibration = PixelToStage(
        um_per_px=um_per_px, rotation_rad=rotation, flip_y=flip, origin_px=(12.0, -7.0)
    )
    back = StageToPixel(calibration).transform(calibration.transform([x_px, y_px]))
    assert np.allclose(back, [x_px, y_px], atol=1e-6 * (1 + abs(x_px) + abs(y_px)))


def test_live_state_trail_error_and_health():
    live = LiveState(StageToPixel(CALIBRATION), trail_points=3)
    for i in range(5):
        live.feed(Detection(found=True, x_px=100.0 + i, y_px=50.0), now_s=i)
    live.feed(Detection(found=False, lost_frames=1), now_s=5)
    assert live.snapshot(5)["trail_px"] == [
        (102.0, 50.0),
        (103.0, 50.0),
        (104.0, 50.0),
    ]  # bounded, lost not added
    live.feed(RobotState(x_um=1.0, y_um=1.0, valid=True), now_s=6)  # no reference yet: no error
    live.feed(ReferencePoint(x_um=4.0, y_um=5.0), now_s=7)
    live.feed(RobotState(x_um=1.0, y_um=1.0, valid=True), now_s=8)
    live.feed(RobotState(x_um=float("nan"), valid=False), now_s=9)
    snap = live.snapshot(9)
    assert snap["error_um"] == [(8, 5.0)]
    assert np.allclose(snap["reference_px"][0], StageToPixel(CALIBRATION).transform([4.0, 5.0]), atol=0.05)
    assert snap["state"]["x_um"] is None  # NaN is not JSON
    live.feed(SupervisorStatus(safe=False, nodes={"vision": "alive", "link": "dead"}), now_s=9)
    live.feed(
        NodeHeartbeat(node="vision", loop_hz=19.6, detail="roi", deadline_misses=2, priority="SCHED_FIFO 20"),
        now_s=9.5,
    )
    nodes = live.snapshot(10)["nodes"]
    assert nodes["vision"] == {
        "state": "alive",
        "loop_hz": 19.6,
        "detail": "roi",
        "heartbeat_age_s": 0.5,
        "priority": "SCHED_FIFO 20",
        "deadline_misses": 2,
    }
    assert nodes["link"]["state"] == "dead" and nodes["link"]["loop_hz"] is None


def test_online_learning_shows_on_or_off_the_samples_learned_and_the_error_falling():
    live = LiveState(StageToPixel(CALIBRATION))
    assert live.snapshot(0)["learning"] == {
        "online": False,
        "job_id": None,
        "learned": 0,
        "model_error_um_s": [],
    }
    live.feed(JobStatus(job_id="a", state="running", kind="track", online=True, learned=4), now_s=1)
    assert live.snapshot(1)["learning"]["model_error_um_s"] == []  # no check yet (error NaN)
    for t, (learned, error) in enumerate([(10, 2.5), (12, 2.5), (20, 1.9), (30, 1.4)], start=2):
        live.feed(
            JobStatus(
                job_id="a",
                state="running",
                kind="track",
                online=True,
                learned=learned,
                model_error_um_s=error,
            ),
            now_s=t,
        )
    learning = live.snapshot(6)["learning"]
    assert learning["online"] and learning["learned"] == 30 and learning["state"] == "running"
    assert learning["model_error_um_s"] == [(2, 2.5), (4, 1.9), (5, 1.4)]  # one point per new check
    live.feed(JobStatus(job_id="b", state="running", kind="track"), now_s=7)  # a job without online learning
    learning = live.snapshot(7)["learning"]
    assert not learning["online"] and learning["job_id"] == "b" and learning["model_error_um_s"] == []


def test_stop_counts_as_confirmed_only_when_the_firmware_reports_the_field_off():
    live = LiveState(StageToPixel(CALIBRATION))
    live.stop_requested(10.0, "127.0.0.1")
    live.feed(FirmwareStatus(link="connected", state="ACTIVE"), now_s=10.02)
    assert not live.snapshot(10.02)["stop"]["confirmed"]
    live.feed(FirmwareStatus(link="disconnected", state="IDLE"), now_s=10.03)  # not the driver speaking
    assert not live.snapshot(10.03)["stop"]["confirmed"]
    live.feed(FirmwareStatus(link="connected", state="IDLE"), now_s=10.05)
    stop = live.snapshot(10.05)["stop"]
    assert stop["confirmed"] and stop["latency_ms"] == 50 and stop["state"] == "IDLE"


def test_encoder_downscales_and_zooms_at_full_resolution():
    pixels = frame_with_discs([(600, 20)], shape=(1000, 2000))
    full, zoom, meta = FrameEncoder(width_px=500, zoom_px=64).encode(pixels, center_px=(600, 20))
    small = cv2.imdecode(np.frombuffer(full, np.uint8), cv2.IMREAD_GRAYSCALE)
    crop = cv2.imdecode(np.frombuffer(zoom, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert small.shape == (250, 500) and meta["scale"] == 0.25
    assert crop.shape == (64, 64) and meta["zoom"] == {
        "x0": 568,
        "y0": 0,
        "side": 64,
    }  # clipped at the top edge
    assert crop[20, 32] < 100  # the disc, at native detail


def test_window_is_clipped_to_the_frame():
    assert Window.around((100, 200), (195, 98), 50) == Window(150, 50, 50)
    assert Window.around((100, 200), None, 500) == Window(50, 0, 100)


def test_mask_preview_follows_the_settings_being_tuned():
    pixels = frame_with_discs([(64, 64)], shape=(128, 128), radius=6)  # area ~113 px
    window = Window(0, 0, 128)
    preview, blobs = mask_preview(pixels, window, DarkBlobDetector(min_area_px=20, max_area_px=5000))
    assert len(blobs) == 1 and abs(blobs[0].x_px - 64) < 0.5 and preview.shape == (128, 128, 3)
    assert preview[64, 64].tolist() == [255, 255, 255]
    _, none = mask_preview(pixels, window, DarkBlobDetector(min_area_px=200, max_area_px=5000))
    assert none == []  # too small for these limits: the operator sees it before changing the rig


def test_candidates_lists_every_plausible_object():
    pixels = frame_with_discs([(100, 100), (500, 300)])
    found = sorted(candidates(pixels, DarkBlobDetector()), key=lambda c: c["x_px"])
    assert len(found) == 2
    assert math.hypot(found[0]["x_px"] - 100, found[0]["y_px"] - 100) < 2
    assert math.hypot(found[1]["x_px"] - 500, found[1]["y_px"] - 300) < 2


@pytest.mark.parametrize("name", ["lemniscate", "circle"])
def test_a_shape_starts_where_the_cellbot_is(name):
    path = shape_path(name, 40.0, 10.0, (7.0, -3.0))
    assert np.allclose(path.position(0.0), [7.0, -3.0]) and path.closed


def test_unknown_shape_names_the_choices():
    with pytest.raises(ValueError, match="lemniscate, circle"):
        shape_path("square", 40.0, 10.0, (0, 0))


def test_player_plays_an_open_path_to_its_end():
    player = PathPlayer()
    player.start(line((0.0, 0.0), (10.0, 0.0), 5.0), now_s=100.0, name="drive to start")
    assert np.allclose(player.reference(101.0), [5.0, 0.0])
    assert player.progress(101.0)["name"] == "drive to start"
    assert player.reference(102.5) is None and player.path is None


def test_session_video_writes_full_and_cropped_files(tmp_path):
    video = SessionVideo(tmp_path / "v", fps=10.0, crop_px=64)
    files = video.start((240, 320), stem="s")
    for i in range(5):
        video.write(frame_with_discs([(100 + 10 * i, 120)], shape=(240, 320)), center_px=(100 + 10 * i, 120))
    video.write(np.zeros((10, 10), np.uint8))  # another camera ROI: skipped, never a broken file
    assert video.stop() == files and video.frames == 5
    for path, size in zip(files, [(320, 240), (64, 64)]):
        capture = cv2.VideoCapture(str(path))
        assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 5
        assert (
            int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
            int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        ) == size
        capture.release()
