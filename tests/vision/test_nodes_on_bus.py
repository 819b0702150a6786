"""Camera, vision and estimator nodes on a real bus (router + nodes in threads, real Zenoh sessions).

Frames carry simulated timestamps; the test steps them in lockstep (next frame
once the last one's state arrived), so nothing depends on the machine's speed.
Waits are bounded only to fail instead of hanging.
"""

import dataclasses
import socket
import threading
import time

import cv2
import numpy as np
import pytest

from cellbot.bus.local_bus import LocalBus
from cellbot.bus.messages import Detection, Frame, RobotState, VisionPick, VisionSettingsUpdate, VisionStatus
from cellbot.bus.zenoh_bus import Bus, BusConfig
from cellbot.nodes.camera import CameraNode
from cellbot.nodes.estimator import EstimatorNode
from cellbot.nodes.vision import VisionNode, updated_settings
from cellbot.rig import CalibrationSettings, CameraSettings, RigConfig, VisionSettings
from cellbot.vision.synthetic import disc_coverage, microscope_frame
from cellbot.vision.tracking_window import Region, TrackingWindow

SHAPE = (480, 640)
UM_PER_PX = 0.5
ORIGIN_PX = (320.0, 240.0)
GIVE_UP_S = 20.0  # only so that a broken node fails the test instead of hanging it


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def rig():
    calibration = CalibrationSettings(um_per_px=UM_PER_PX, origin_px=list(ORIGIN_PX))
    config = RigConfig(name="visiontest", calibration=calibration)
    config.bus = BusConfig(rig="visiontest", router=f"tcp/127.0.0.1:{free_port()}", lease_ms=500)
    return config


class RunningNodes:
    """Each node on its own peer session (or on `shared`, a session already open), its loop in a
    thread; stopped, and the sessions it opened closed, on exit."""

    def __init__(self, rig, *classes, shared=None):
        self.rig, self.classes, self.shared = rig, classes, shared
        self.nodes, self.threads, self.buses = [], [], []

    def __enter__(self):
        for cls in self.classes:
            bus = self.shared or Bus(self.rig.bus, cls.NAME)
            node = cls(self.rig, bus)
            thread = threading.Thread(target=node.run, name=cls.NAME, daemon=True)
            self.nodes.append(node), self.threads.append(thread)
            if bus is not self.shared:
                self.buses.append(bus)
            thread.start()
        return self

    def __exit__(self, *exc):
        for node in self.nodes:
            node.stopping.set()
        for thread in self.threads:
            thread.join(5)
        for bus in self.buses:
            bus.close()


def wait_for(inbox, accept, timeout_s=1.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = inbox.get(timeout_s=0.05)
        if msg is not None and accept(msg):
            return msg
    return None


# Vision runs on its own peer session, the estimator on the router's: two peers do not yet reach each
# other through the router (host/bus opens nodes as zenoh peers with gossip off; reported to its owner).
def test_frames_in_detections_and_states_out(rig):
    velocity_px_s = np.array([40.0, -25.0])
    with (
        Bus(rig.bus, "router", as_router=True) as router,
        RunningNodes(rig, VisionNode),
        RunningNodes(rig, EstimatorNode, shared=router),
    ):
        detections = router.subscribe(Detection)
        states = router.subscribe(RobotState)
        frames = router.publisher(Frame)
        got = []
        give_up = time.monotonic() + GIVE_UP_S
        for i in range(12):
            t_ns = 1_000_000_000 + i * 100_000_000  # simulated camera time, 10 fps
            truth_px = np.array([200.0, 300.0]) + velocity_px_s * i * 0.1
            pixels = microscope_frame(SHAPE, tuple(truth_px), seed=9)
            state = None
            while state is None:  # the first frames may be sent before the nodes' subscriptions are known
                assert time.monotonic() < give_up, "the vision and estimator nodes did not answer"
                frames.put(Frame(t_ns, 0, pixels))
                detection = wait_for(detections, lambda d, t_ns=t_ns: d.t_ns == t_ns)
                state = detection and wait_for(states, lambda s, t_ns=t_ns: s.t_ns == t_ns)
            got.append((truth_px, detection, state))
    for truth_px, detection, state in got:
        assert detection.found and detection.lost_frames == 0 and detection.quality > 0.5
        assert np.hypot(detection.x_px - truth_px[0], detection.y_px - truth_px[1]) < 0.5
        truth_um = UM_PER_PX * np.array([truth_px[0] - ORIGIN_PX[0], ORIGIN_PX[1] - truth_px[1]])
        assert (detection.x_um, detection.y_um) == pytest.approx(tuple(truth_um), abs=0.25)
        assert (state.x_um, state.y_um) == (detection.x_um, detection.y_um)
    assert [s.valid for _, _, s in got] == [False] * 6 + [True] * 6
    velocity_um_s = UM_PER_PX * velocity_px_s * [1, -1]
    for _, _, state in got[6:]:
        assert (state.vx_um_s, state.vy_um_s) == pytest.approx(tuple(velocity_um_s), abs=1.0)


def fields_but_seq(msg) -> dict:
    """A message's fields but its sequence numbers (the live test resends its warm-up frame)."""
    return {k: v for k, v in dataclasses.asdict(msg).items() if k not in ("seq", "frame_seq")}


def test_the_in_process_bus_drives_the_same_node_steps_to_the_same_messages(rig):
    """What the lockstep rig relies on: frames in -> the very Detections and RobotStates the live nodes publish.

    A blank warm-up frame (nothing to find, so the nodes keep no state of it but a lost count that the
    next found frame clears) is resent until the nodes answer it: zenoh drops what is published
    before the subscribers are matched. After it, each frame is sent once, so a loaded machine only
    slows the test down; it cannot make the live nodes see a frame twice."""
    blank = np.zeros(SHAPE, np.uint8)
    frames = [
        (1_000_000_000 + i * 100_000_000, microscope_frame(SHAPE, (200.0 + 4 * i, 300.0 - 2.5 * i), seed=9))
        for i in range(10)
    ]
    live = []
    with (
        Bus(rig.bus, "router", as_router=True) as router,
        RunningNodes(rig, VisionNode),
        RunningNodes(rig, EstimatorNode, shared=router),
    ):
        detections, states = router.subscribe(Detection), router.subscribe(RobotState)
        publisher = router.publisher(Frame)
        give_up = time.monotonic() + GIVE_UP_S
        while wait_for(states, lambda s: s.t_ns == 1) is None:
            assert time.monotonic() < give_up, "the vision and estimator nodes did not answer"
            publisher.put(Frame(1, 0, blank))
        for t_ns, pixels in frames:
            publisher.put(Frame(t_ns, 0, pixels))
            detection = wait_for(detections, lambda d, t_ns=t_ns: d.t_ns == t_ns, GIVE_UP_S)
            state = detection and wait_for(states, lambda s, t_ns=t_ns: s.t_ns == t_ns, GIVE_UP_S)
            assert state is not None, "the vision and estimator nodes did not answer"
            live.append((detection, state))

    bus = LocalBus(rig.bus, clock_ns=lambda: 0)
    vision, estimator = VisionNode(rig, bus), EstimatorNode(rig, bus)
    for node in (vision, estimator):
        node.setup()
    local_detections, local_states = bus.subscribe(Detection), bus.subscribe(RobotState)
    local_frames = bus.publisher(Frame)
    stepped = []
    for t_ns, pixels in [(1, blank), *frames]:
        local_frames.put(Frame(t_ns, 0, pixels))
        vision.process_pending()
        estimator.process_pending()
        stepped.append((local_detections.get(0), local_states.get(0)))
    stepped = stepped[1:]
    assert len(stepped) == len(live) == len(frames)
    for (live_detection, live_state), (detection, state) in zip(live, stepped, strict=True):
        np.testing.assert_equal(fields_but_seq(detection), fields_but_seq(live_detection))  # NaN == NaN here
        np.testing.assert_equal(fields_but_seq(state), fields_but_seq(live_state))
    assert stepped[-1][1].valid


def test_a_frame_without_the_robot_gives_a_lost_detection_and_an_invalid_state(rig):
    with (
        Bus(rig.bus, "router", as_router=True) as router,
        RunningNodes(rig, VisionNode),
        RunningNodes(rig, EstimatorNode, shared=router),
    ):
        detections, states = router.subscribe(Detection), router.subscribe(RobotState)
        frames = router.publisher(Frame)
        give_up = time.monotonic() + GIVE_UP_S
        state = None
        while state is None:
            assert time.monotonic() < give_up, "the vision and estimator nodes did not answer"
            frames.put(Frame(5, 0, np.full(SHAPE, 170, np.uint8)))
            detection = wait_for(detections, lambda d: d.t_ns == 5)
            state = detection and wait_for(states, lambda s: s.t_ns == 5)
    assert not detection.found and detection.lost_frames >= 1 and np.isnan(detection.x_um)
    assert not state.valid


def test_camera_node_publishes_an_image_sequence(rig, tmp_path):
    for i in range(40):
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), np.full((30, 50), i + 100, np.uint8))
    rig.camera = CameraSettings(
        source=f"file:{tmp_path}/*.png", fps=200.0, roi=[10, 5, 20, 10], inline_vision=False
    )
    received = []
    with Bus(rig.bus, "router", as_router=True) as router:
        router.subscribe(Frame, callback=received.append)
        with RunningNodes(rig, CameraNode) as running:
            running.threads[0].join(GIVE_UP_S)  # the node stops by itself at the end of the sequence
            assert not running.threads[0].is_alive()
            assert running.nodes[0].detail.endswith("end of file")
    assert received, "no frame arrived"
    for frame in received:  # frames sent before the subscription was matched are missing, not wrong
        assert frame.pixels.shape == (10, 20) and (frame.roi_x, frame.roi_y) == (10, 5)
        assert int(frame.pixels[0, 0]) == 100 + frame.seq - 1
    assert [f.seq for f in received] == sorted(f.seq for f in received)


def test_tracking_window_follows_detections_with_whole_frames_as_told():
    window = TrackingWindow(window_px=100, full_frame_every=4)
    sensor = Region(0, 0, 640, 480)
    assert window.next_region(sensor) == sensor  # nothing tracked yet
    kinds = []
    for _ in range(8):
        window.observe(True, 300.4, 200.0)
        kinds.append(window.next_region(sensor))
    assert kinds == [Region(250, 150, 100, 100)] * 3 + [sensor] + [Region(250, 150, 100, 100)] * 3 + [sensor]
    window.observe(True, 630.0, 5.0)  # at the sensor's corner: the window stays on the sensor, full size
    assert window.next_region(sensor) == Region(540, 0, 100, 100)
    window.observe(False, float("nan"), float("nan"))  # vision lost it: whole frames until found again
    assert [window.next_region(sensor) for _ in range(3)] == [sensor] * 3


def test_tracking_window_falls_back_to_whole_frames_without_fresh_detections():
    window = TrackingWindow(window_px=64, full_frame_every=100, stale_frames=2)
    bounds = Region(100, 50, 300, 200)  # an image that is itself a region of the sensor
    window.observe(True, 250.0, 150.0)
    assert [window.next_region(bounds) for _ in range(4)] == [Region(218, 118, 64, 64)] * 2 + [bounds] * 2
    pixels = np.arange(200 * 300, dtype=np.int32).reshape(200, 300) % 251
    window.observe(True, 250.0, 150.0)
    cut, x, y = window.cut(pixels.astype(np.uint8), 100, 50)
    assert (x, y) == (218, 118) and cut.shape == (64, 64)
    np.testing.assert_array_equal(cut, pixels[68:132, 118:182])


def test_a_tracking_window_smaller_than_the_vision_search_is_refused():
    with pytest.raises(ValueError, match="track_window_px = 100 is smaller than vision.roi_px = 256"):
        TrackingWindow.from_settings(CameraSettings(track_window_px=100), VisionSettings())
    assert TrackingWindow.from_settings(CameraSettings(), VisionSettings()) is None  # 0: always whole frames
    with pytest.raises(ValueError, match="track_window_px 0 \\(off\\) or >= 16"):
        CameraSettings(track_window_px=8).check()


def test_camera_node_sends_windows_around_what_vision_tracks(rig, tmp_path):
    truth = [(200.0 + 3 * i, 300.0 - 2 * i) for i in range(60)]
    for i, xy in enumerate(truth):
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), microscope_frame(SHAPE, xy, seed=9))
    rig.camera = CameraSettings(
        source=f"file:{tmp_path}/*.png",
        fps=20.0,
        track_window_px=256,
        full_frame_every=5,
        inline_vision=False,
    )
    rig.vision = VisionSettings(roi_px=128)
    received = []
    with Bus(rig.bus, "router", as_router=True) as router:
        router.subscribe(Frame, callback=received.append)
        with RunningNodes(rig, VisionNode), RunningNodes(rig, CameraNode) as camera:
            camera.threads[0].join(GIVE_UP_S)
    windows = [f for f in received if f.pixels.shape != SHAPE]
    assert windows, "the camera never sent a tracking window"
    for frame in windows:
        assert frame.pixels.shape == (256, 256)
        x, y = truth[frame.seq - 1]  # the seq-th image: the window holds the cellbot, well inside
        assert 64 <= x - frame.roi_x <= 192 and 64 <= y - frame.roi_y <= 192
        image = microscope_frame(SHAPE, (x, y), seed=9)
        np.testing.assert_array_equal(
            frame.pixels, image[frame.roi_y : frame.roi_y + 256, frame.roi_x : frame.roi_x + 256]
        )
    # a whole frame at least every full_frame_every frames sent: judged between whole frames with every
    # frame in between received (on a loaded machine the bus may drop one, a whole frame too)
    seqs = {f.seq for f in received}
    whole = [f.seq for f in received if f.pixels.shape == SHAPE]
    runs = [b - a for a, b in zip(whole, whole[1:]) if seqs >= set(range(a, b))]
    assert len(runs) >= 5 and max(runs) <= 5, (whole, sorted(seqs))


def two_cellbots(a_xy, b_xy) -> np.ndarray:
    """A frame with two dark objects: the robot-like one at a_xy (darker, in a cell: acquisition's
    choice) and a slightly fainter one at b_xy."""
    image = microscope_frame(SHAPE, a_xy, debris=10, seed=5).astype(np.float32)
    image *= 1.0 - 0.5 * disc_coverage(SHAPE, b_xy[0], b_xy[1], 5.0)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


class LockstepVision:
    """The vision node on its own session, driven frame by frame from the router's session."""

    def __init__(self, router):
        self.detections = router.subscribe(Detection)
        self.status = router.subscribe(VisionStatus, depth=64)
        self.frames, self.picks = router.publisher(Frame), router.publisher(VisionPick)
        self.updates = router.publisher(VisionSettingsUpdate)
        self.t_ns, self.answered = 1_000_000_000, 0
        self.give_up = time.monotonic() + GIVE_UP_S

    def detect(self, pixels) -> Detection:
        self.t_ns += 100_000_000
        detection = None
        while detection is None:  # the first frames may be sent before the node's subscription is known
            assert time.monotonic() < self.give_up, "the vision node did not answer"
            self.frames.put(Frame(self.t_ns, 0, pixels))
            detection = wait_for(self.detections, lambda d: d.t_ns == self.t_ns)
        return detection

    def ask(self, publisher, request) -> VisionStatus:
        """Send a request until the node's status answers it (the answer counter grows)."""
        answer = None
        while answer is None:
            assert time.monotonic() < self.give_up, "the vision node did not answer the request"
            publisher.put(request)
            answer = wait_for(self.status, lambda s: s.answered > self.answered)
        self.answered = answer.answered
        return answer


def test_vision_node_tracks_the_object_the_operator_picks(rig):
    with Bus(rig.bus, "router", as_router=True) as router, RunningNodes(rig, VisionNode):
        vision = LockstepVision(router)
        a, b = np.array([200.0, 240.0]), np.array([420.0, 260.0])
        first = vision.detect(two_cellbots(a, b))
        assert first.found and np.hypot(first.x_px - a[0], first.y_px - a[1]) < 0.5  # its own choice
        answer = vision.ask(vision.picks, VisionPick(x_px=b[0] + 6, y_px=b[1] - 4, source="test"))
        assert answer.ok and answer.request == "pick" and answer.target == "picked", answer.text
        assert answer.picked_px == pytest.approx(list(b), abs=0.5) and answer.source == "test"
        step = np.array([-6.0, 2.0])  # the two approach each other: tracking must stay on the picked one
        for i in range(1, 8):
            detection = vision.detect(two_cellbots(a - step * i, b + step * i))
            assert (
                detection.found
                and np.hypot(*(np.array([detection.x_px, detection.y_px]) - (b + step * i))) < 0.5
            )
        missed = vision.ask(vision.picks, VisionPick(x_px=600.0, y_px=60.0))
        assert (
            not missed.ok and "no plausible cellbot" in missed.text and missed.picked_px == answer.picked_px
        )


def test_vision_node_applies_settings_and_refuses_bad_ones(rig):
    with Bus(rig.bus, "router", as_router=True) as router, RunningNodes(rig, VisionNode):
        vision = LockstepVision(router)
        frame = microscope_frame(SHAPE, (300.0, 200.0), seed=9)
        assert vision.detect(frame).found
        bad = vision.ask(vision.updates, VisionSettingsUpdate(blur_px=4, max_area_px=40))
        assert not bad.ok and "blur_px is an odd kernel side" in bad.text and "nothing changed" in bad.text
        assert bad.settings["max_area_px"] == 5000 and vision.detect(frame).found
        small = vision.ask(
            vision.updates, VisionSettingsUpdate(max_area_px=40, source="test")
        )  # robot: ~78 px
        assert small.ok and small.settings["max_area_px"] == 40 and "max_area_px = 40" in small.text
        assert not vision.detect(frame).found  # obeyed: the robot is now too large to be one
        back = vision.ask(vision.updates, VisionSettingsUpdate(max_area_px=5000, threshold=110))
        assert back.ok and back.settings["threshold"] == 110 and vision.detect(frame).found


def test_settings_updates_follow_the_rig_files_rules():
    vision = VisionSettings()
    assert updated_settings(vision, VisionSettingsUpdate(threshold=90.0, roi_px=128)) == VisionSettings(
        threshold=90, roi_px=128
    )
    for update, match in [
        (VisionSettingsUpdate(min_area_px=6000), "need 0 < min_area_px < max_area_px"),
        (VisionSettingsUpdate(threshold=300), "threshold = 300 is above 255"),
        (VisionSettingsUpdate(blur_px=2.5), "blur_px = 2.5 must be a whole number"),
        (VisionSettingsUpdate(dark_contrast="lots"), "dark_contrast = 'lots' is not a number"),
        (VisionSettingsUpdate(roi_px=float("nan")), "roi_px = nan is not a number"),
    ]:
        with pytest.raises(ValueError, match=match):
            updated_settings(vision, update)
    tunable = {f.name for f in dataclasses.fields(VisionSettingsUpdate)} - {"t_ns", "seq", "source"}
    assert tunable == {f.name for f in dataclasses.fields(VisionSettings)}  # one list of settings


def test_camera_node_with_inline_vision_sends_states_for_every_frame_and_frames_at_their_own_rate(
    rig, tmp_path
):
    """Vision and the estimator in the camera process: a Detection and a RobotState leave it per
    captured frame, whole frames only at frames_fps (here every 4th of a 20 fps sequence)."""
    truth = [(200.0 + 3 * i, 300.0 - 2 * i) for i in range(60)]
    for i, xy in enumerate(truth):
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), microscope_frame(SHAPE, xy, seed=9))
    rig.camera = CameraSettings(source=f"file:{tmp_path}/*.png", fps=20.0, frames_fps=5.0)
    detections, states, frames = [], [], []
    with Bus(rig.bus, "router", as_router=True) as router:
        router.subscribe(Detection, callback=detections.append)
        router.subscribe(RobotState, callback=states.append)
        router.subscribe(Frame, callback=frames.append)
        with RunningNodes(rig, CameraNode) as camera:
            camera.threads[0].join(GIVE_UP_S)
    assert len(detections) >= 40 and len(states) >= 40  # those before the subscriptions matched are missing
    for detection in detections:
        x, y = truth[detection.frame_seq - 1]
        assert detection.found and abs(detection.x_px - x) < 1.0 and abs(detection.y_px - y) < 1.0
    assert {s.t_ns for s in states} <= {
        d.t_ns for d in detections
    }  # a state per detection, at its frame's time
    assert states[-1].valid
    assert 0 < len(frames) <= len(truth) // 3
    assert all(f.pixels.shape == SHAPE for f in frames)
