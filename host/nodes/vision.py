"""The vision node: every camera frame -> one Detection (found or not), in pixels and stage um.

It takes the newest frame only (a late frame is worth less than a fresh one)
and stamps the detection with the frame's own time, so the estimator
differentiates over capture times, not over processing times. OpenCV runs on
one thread here: the work per frame is a few small windows, and on a busy
machine its thread pool only adds wake-up delays (full-frame p99 3.6 ms with
two threads, 1.3 ms with one; host/vision/benchmarks.py).

Operators steer it while it runs (the dashboard): a VisionPick names which
object is the cellbot (picked in the newest frame processed, the one closest
to what the operator saw), and a VisionSettingsUpdate retunes the tracker,
checked by the rig file's own rules. Each answer, and once a second the
settings in effect, go out as VisionStatus. At most every [obstacles]
publish_period_s, the obstacles (other cells, debris) in the frame go out as
Obstacles, after the frame's Detection (a whole frame costs tens of ms).
"""

from __future__ import annotations

import dataclasses
import math
import time

import cv2

from ..bus.messages import Detection, Frame, Obstacles, VisionPick, VisionSettingsUpdate, VisionStatus
from ..bus.zenoh_bus import Inbox
from ..rig import VisionSettings
from ..settings_file import validate
from ..vision import CellbotTracker, PixelToStage
from ..vision.obstacles import ObstacleFinder
from .base import HEARTBEAT_PERIOD_S, Node

STATUS_PERIOD_S = 1.0


class VisionNode(Node):
    NAME = "vision"

    def setup(self) -> None:
        self.frames = self.bus.subscribe(Frame, newest_only=True)
        self.vision = VisionService(self.rig, self.bus)

    def step(self) -> None:
        self.frames.wait(timeout_s=HEARTBEAT_PERIOD_S)
        self.process_pending()

    def process_pending(self) -> None:
        """Operator requests, the status when due, and the newest frame if one came; never waits."""
        self.vision.serve_requests()
        frame = self.frames.get(0)
        if frame is not None:
            self.process(frame)

    def process(self, frame: Frame) -> None:
        """One frame -> one Detection, stamped with the frame's time."""
        self.vision.process(frame)
        self.detail = self.vision.detail


class VisionService:
    """Vision's work on the bus, whichever process runs it (the vision node, or the camera node with
    [camera] inline_vision): each frame -> one Detection, operator requests -> VisionStatus."""

    def __init__(self, rig, bus):
        cv2.setNumThreads(1)
        self._bus = bus  # its clock: the wall clock live, the simulator's in lockstep
        self.settings = rig.vision
        self.tracker = CellbotTracker.from_settings(self.settings)
        self.calibration = PixelToStage.from_settings(rig.calibration)
        self.publisher = bus.publisher(Detection)
        self.requests = Inbox(64)
        bus.subscribe(VisionPick, callback=self.requests.put)
        bus.subscribe(VisionSettingsUpdate, callback=self.requests.put)
        self.status = VisionStatus(settings=dataclasses.asdict(self.settings))
        self.status_publisher = bus.publisher(VisionStatus)
        self.obstacle_finder = ObstacleFinder.from_settings(rig.obstacles, self.calibration)
        self.obstacles_period_s = rig.obstacles.publish_period_s
        self.cellbot_radius_um = rig.control.robot_radius_um
        self.obstacles_publisher = bus.publisher(Obstacles)
        self._next_obstacles_s = 0.0
        self.detail = ""
        self._next_status_s = 0.0
        self._last_frame: Frame | None = None

    def serve_requests(self) -> None:
        """Answer what operators asked, and say the settings in effect once a second."""
        for request in self.requests.drain():
            self._answer(request)
        if self._bus.clock_ns() * 1e-9 >= self._next_status_s:
            self._publish_status()

    def process(self, frame: Frame) -> Detection:
        """The frame's Detection, published (and returned)."""
        detection = self.detect(frame)
        self.publisher.put(detection)
        self.publish_obstacles_when_due(frame, detection)
        return detection

    def publish_obstacles_when_due(self, frame: Frame, detection: Detection) -> None:
        """The frame's obstacles (the cellbot left out) as Obstacles, when [obstacles] publish_period_s is up."""
        now_s = self._bus.clock_ns() * 1e-9
        if not self.obstacles_period_s or now_s < self._next_obstacles_s:
            return
        self._next_obstacles_s = now_s + self.obstacles_period_s
        seen = self.obstacle_finder.find(
            frame.pixels,
            cellbot_um=(detection.x_um, detection.y_um) if detection.found else None,
            cellbot_radius_um=self.cellbot_radius_um,
            roi_x=frame.roi_x,
            roi_y=frame.roi_y,
        )
        height, width = frame.pixels.shape
        self.obstacles_publisher.put(
            Obstacles(
                t_ns=frame.t_ns,
                frame_seq=frame.seq,
                x_um=[o.x_um for o in seen],
                y_um=[o.y_um for o in seen],
                radius_um=[o.radius_um for o in seen],
                region_px=[frame.roi_x, frame.roi_y, width, height],
            )
        )

    def detect(self, frame: Frame) -> Detection:
        """The frame's Detection, not yet published (the camera node sends the state first)."""
        started = time.perf_counter()
        track = self.tracker.update(frame.pixels, frame.roi_x, frame.roi_y)
        self._last_frame = frame
        x_um, y_um = (
            self.calibration.transform((track.x_px, track.y_px)) if track.found else (math.nan, math.nan)
        )
        detection = Detection(
            t_ns=frame.t_ns,
            frame_seq=frame.seq,
            found=track.found,
            x_px=track.x_px,
            y_px=track.y_px,
            x_um=float(x_um),
            y_um=float(y_um),
            quality=track.quality,
            lost_frames=track.lost_frames,
        )
        self.detail = (
            f"{track.searched} search {1e3 * (time.perf_counter() - started):.2f} ms; "
            f"target {self.status.target}"
        )
        return detection

    # ---- operator requests ------------------------------------------------------------------

    def _answer(self, request: VisionPick | VisionSettingsUpdate) -> None:
        kind = "pick" if isinstance(request, VisionPick) else "settings"
        try:
            text = self._pick(request) if isinstance(request, VisionPick) else self._retune(request)
            ok = True
        except ValueError as exc:
            text, ok = str(exc), False
        self.status = dataclasses.replace(
            self.status,
            answered=self.status.answered + 1,
            request=kind,
            ok=ok,
            text=text,
            source=request.source,
        )
        self._publish_status()

    def _pick(self, pick: VisionPick) -> str:
        frame = self._last_frame
        if frame is None:
            raise ValueError("no camera frame processed yet: nothing to pick from")
        x, y = float(pick.x_px), float(pick.y_px)
        track = self.tracker.pick(frame.pixels, x, y, frame.roi_x, frame.roi_y)
        if track is None:
            raise ValueError(
                f"no plausible cellbot within {self.settings.roi_px // 2} px of ({x:.0f}, {y:.0f}); "
                "still tracking the object it had (click on a candidate, or retune the detector)"
            )
        self.status = dataclasses.replace(
            self.status, target="picked", picked_px=[round(track.x_px, 1), round(track.y_px, 1)]
        )
        return (
            f"tracking the object at ({track.x_px:.1f}, {track.y_px:.1f}) px (clicked at ({x:.0f}, {y:.0f}))"
        )

    def _retune(self, update: VisionSettingsUpdate) -> str:
        settings = updated_settings(self.settings, update)
        tracker = CellbotTracker.from_settings(settings)
        tracker.last_xy, tracker.lost_frames = (
            self.tracker.last_xy,
            self.tracker.lost_frames,
        )  # keep the target
        changed = {k: v for k, v in dataclasses.asdict(settings).items() if getattr(self.settings, k) != v}
        self.settings, self.tracker = settings, tracker
        self.status = dataclasses.replace(self.status, settings=dataclasses.asdict(settings))
        if not changed:
            return "settings unchanged (already in effect)"
        return "applied " + ", ".join(f"{k} = {v}" for k, v in changed.items())

    def _publish_status(self) -> None:
        self.status_publisher.put(dataclasses.replace(self.status, t_ns=0))
        self._next_status_s = self._bus.clock_ns() * 1e-9 + STATUS_PERIOD_S


def updated_settings(current: VisionSettings, update: VisionSettingsUpdate) -> VisionSettings:
    """`current` with the update's given values, checked by the rig file's rules (ValueError says which)."""
    changes = {}
    for f in dataclasses.fields(current):
        value = getattr(update, f.name, None)
        if value is None:
            continue
        kind = type(getattr(current, f.name))
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(
                f"vision settings refused: {f.name} = {value!r} is not a number; nothing changed"
            )
        if kind is int and value != int(value):
            raise ValueError(
                f"vision settings refused: {f.name} = {value} must be a whole number; nothing changed"
            )
        changes[f.name] = kind(value)
    settings = dataclasses.replace(current, **changes)
    try:
        validate(settings)
    except ValueError as exc:
        raise ValueError(f"vision settings refused: {exc}; nothing changed") from None
    return settings
