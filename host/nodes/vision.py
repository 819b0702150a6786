"""The vision node: every camera frame -> one Detection (found or not), in pixels and stage um.

It takes the newest frame only (a late frame is worth less than a fresh one)
and stamps the detection with the frame's own time, so the estimator
differentiates over capture times, not over processing times. OpenCV runs on
one thread here: the work per frame is a few small windows, and on a busy
machine its thread pool only adds wake-up delays (full-frame p99 3.6 ms with
two threads, 1.3 ms with one; host/vision/benchmarks.py).
"""

from __future__ import annotations

import math
import time

import cv2

from ..bus.messages import Detection, Frame
from ..vision import CellbotTracker, PixelToStage
from .base import HEARTBEAT_PERIOD_S, Node


class VisionNode(Node):
    NAME = "vision"

    def setup(self) -> None:
        cv2.setNumThreads(1)
        self.tracker = CellbotTracker.from_settings(self.rig.vision)
        self.calibration = PixelToStage.from_settings(self.rig.calibration)
        self.frames = self.bus.subscribe(Frame, newest_only=True)
        self.publisher = self.bus.publisher(Detection)

    def step(self) -> None:
        frame = self.frames.get(timeout_s=HEARTBEAT_PERIOD_S)
        if frame is None:
            return
        started = time.perf_counter()
        track = self.tracker.update(frame.pixels, frame.roi_x, frame.roi_y)
        x_um, y_um = self.calibration.transform((track.x_px, track.y_px)) if track.found else (math.nan, math.nan)
        self.publisher.put(Detection(t_ns=frame.t_ns, frame_seq=frame.seq, found=track.found, x_px=track.x_px,
                                     y_px=track.y_px, x_um=float(x_um), y_um=float(y_um), quality=track.quality,
                                     lost_frames=track.lost_frames))  # fmt: skip
        self.detail = f"{track.searched} search {1e3 * (time.perf_counter() - started):.2f} ms"
