"""Camera, vision and estimator nodes on a real bus (router + nodes in threads, real Zenoh sessions).

Frames carry simulated timestamps; the test steps them in lockstep (next frame
once the last one's state arrived), so nothing depends on the machine's speed.
Waits are bounded only to fail instead of hanging.
"""

import socket
import threading
import time

import cv2
import numpy as np
import pytest

from cellbot.bus.messages import Detection, Frame, RobotState
from cellbot.bus.zenoh_bus import Bus, BusConfig
from cellbot.nodes.camera import CameraNode
from cellbot.nodes.estimator import EstimatorNode
from cellbot.nodes.vision import VisionNode
from cellbot.rig import CalibrationSettings, CameraSettings, RigConfig
from cellbot.vision.synthetic import microscope_frame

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


def wait_for(inbox, accept):
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        msg = inbox.get(timeout_s=0.05)
        if msg is not None and accept(msg):
            return msg
    return None


# Vision runs on its own peer session, the estimator on the router's: two peers do not yet reach each
# other through the router (host/bus opens nodes as zenoh peers with gossip off; reported to its owner).
def test_frames_in_detections_and_states_out(rig):
    velocity_px_s = np.array([40.0, -25.0])
    with Bus(rig.bus, "router", as_router=True) as router, RunningNodes(rig, VisionNode), \
            RunningNodes(rig, EstimatorNode, shared=router):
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
                detection = wait_for(detections, lambda d: d.t_ns == t_ns)
                state = detection and wait_for(states, lambda s: s.t_ns == t_ns)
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


def test_a_frame_without_the_robot_gives_a_lost_detection_and_an_invalid_state(rig):
    with Bus(rig.bus, "router", as_router=True) as router, RunningNodes(rig, VisionNode), \
            RunningNodes(rig, EstimatorNode, shared=router):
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
    rig.camera = CameraSettings(source=f"file:{tmp_path}/*.png", fps=200.0, roi=[10, 5, 20, 10])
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
