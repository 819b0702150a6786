"""The camera node: frames from a capture source onto the bus key camera/frame.

Sources, by the rig file's [camera] source:
- `opencv:<index or url>`: an OpenCV VideoCapture device (webcam, V4L2, stream URL);
- `genicam[:<serial>]`: a GenICam camera (the lab's FLIR is USB3 Vision) through the
  optional `harvesters` package and the camera maker's GenTL producer (.cti);
- `file:<video>` or `file:<image glob>`: a recording, replayed at `fps`; the node
  stops at its end;
- `sim`: the simulator publishes frames itself, so this node refuses to start.
Exposure, frame rate and ROI are applied where the source supports them (a ROI
the device cannot set is cropped here). Frames are 8-bit grayscale and carry
their sensor offset (roi_x, roi_y) and the capture time.

With [camera] inline_vision (the default) vision and the estimator run here, on
each frame as it is captured: the frame path to the controller moves a Detection
and a RobotState between processes, never the 5 MB frame; whole frames go out on
camera/frame at [camera] frames_fps for the dashboard and the recorder, after the
state.

Otherwise, with [camera] track_window_px set, the node follows vision's newest Detection and
sends only a window around the cellbot, with a whole frame every full_frame_every
frames and while vision has lost it (host/vision/tracking_window.py). The window
is cut from the captured image here: what it saves is the bus and the vision
node's copies of a 5 MB frame, which dominate the frame's latency (docs/bus.md).
"""

from __future__ import annotations

import glob
import os
import time
from pathlib import Path

import cv2
import numpy as np

from ..bus.messages import Detection, Frame
from ..errors import DeviceError
from ..vision.tracking_window import TrackingWindow
from .base import Node
from .estimator import EstimatorService
from .vision import VisionService

READ_TIMEOUT_S = 2.0  # a live camera silent this long has stopped delivering


class CameraError(DeviceError):
    """The camera source cannot be opened or read; the message names it and what to do."""


class OpenCvSource:
    """An OpenCV VideoCapture device or URL; exposure in the V4L2 unit of 100 us."""

    def __init__(self, device: str, fps: float, exposure_us: float, roi: list[int]):
        self.name = f"opencv:{device}"
        log = cv2.utils.logging
        previous = log.getLogLevel()
        log.setLogLevel(
            log.LOG_LEVEL_ERROR
        )  # our one-line error says it; OpenCV's back-end warnings add noise
        try:
            self._cap = cv2.VideoCapture(int(device) if device.isdigit() else device)
        finally:
            log.setLogLevel(previous)
        if not self._cap.isOpened():
            raise CameraError(
                f"camera source {self.name!r}: cannot open it; check that the camera is connected "
                "(ls /dev/video*) and not in use, or set [camera] source in the rig file"
            )
        self._cap.set(cv2.CAP_PROP_FPS, fps)
        if exposure_us:
            self._cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)  # V4L2: manual exposure
            self._cap.set(cv2.CAP_PROP_EXPOSURE, exposure_us / 100.0)
        self._roi = roi

    def read(self) -> tuple[np.ndarray, int, int] | None:
        ok, image = self._cap.read()
        if not ok:
            raise CameraError(
                f"camera source {self.name!r}: stopped delivering frames; check its cable and restart"
            )
        return crop(to_gray(image), self._roi)

    def close(self) -> None:
        self._cap.release()


class FileSource:
    """A video file or a sorted image sequence, replayed at `fps`; read() is None at the end."""

    def __init__(self, pattern: str, fps: float, roi: list[int]):
        self.name = f"file:{pattern}"
        self._period_s = 1.0 / fps
        self._roi = roi
        self._next_s = time.monotonic()
        self._cap = None
        if any(ch in pattern for ch in "*?["):
            self._images = sorted(glob.glob(pattern))
            if not self._images:
                raise CameraError(
                    f"camera source {self.name!r}: no file matches; give a video file or a glob "
                    "of image files (e.g. file:run1/*.png)"
                )
        else:
            if not Path(pattern).is_file():
                raise CameraError(
                    f"camera source {self.name!r}: no such file; give an existing video file or a "
                    "glob of image files"
                )
            if cv2.haveImageReader(pattern):
                raise CameraError(
                    f"camera source {self.name!r}: is a single image, not a recording; give a video "
                    f"file or a glob of images (e.g. file:{Path(pattern).parent / '*.png'})"
                )
            self._images = []
            self._cap = cv2.VideoCapture(pattern)
            if not self._cap.isOpened() or not self._cap.grab():
                raise CameraError(
                    f"camera source {self.name!r}: OpenCV cannot decode it; convert it to an .avi "
                    "or .mp4 video, or export the frames as images"
                )
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)  # the grab above only proved a frame is there

    def read(self) -> tuple[np.ndarray, int, int] | None:
        delay_s = self._next_s - time.monotonic()
        if delay_s > 0:
            time.sleep(delay_s)
        self._next_s = max(self._next_s + self._period_s, time.monotonic() - self._period_s)
        if self._cap is not None:
            ok, image = self._cap.read()
            return crop(to_gray(image), self._roi) if ok else None
        if not self._images:
            return None
        path = self._images.pop(0)
        still = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
        if still is None:
            raise CameraError(f"camera source {self.name!r}: {path} is not an image OpenCV can read")
        return crop(still, self._roi)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()


class GenicamSource:
    """A GenICam camera through harvesters: Mono8, exposure, frame rate and ROI set on the device."""

    def __init__(self, serial: str, fps: float, exposure_us: float, roi: list[int], cti_file: str):
        self.name = "genicam" + (f":{serial}" if serial else "")
        try:
            from harvesters.core import Harvester
        except ImportError:
            raise CameraError(
                f"camera source {self.name!r} needs the harvesters package: pip install "
                "'cellbot[genicam]', and the camera maker's GenTL producer"
            ) from None
        producers = [cti_file] if cti_file else gentl_producers()
        if not producers or not all(Path(p).is_file() for p in producers):
            raise CameraError(
                f"camera source {self.name!r}: no GenTL producer (.cti) found; install the camera "
                "maker's SDK (FLIR: Spinnaker), set [camera] cti_file or $GENICAM_GENTL64_PATH"
            )
        self._harvester = Harvester()
        for path in producers:
            self._harvester.add_file(path)
        self._harvester.update()
        if not self._harvester.device_info_list:
            self._harvester.reset()
            raise CameraError(
                f"camera source {self.name!r}: no camera found; check the USB3 cable and that no "
                "other program holds the camera"
            )
        try:
            self._acquirer = self._harvester.create({"serial_number": serial} if serial else 0)
        except (ValueError, IndexError) as exc:
            self._harvester.reset()
            raise CameraError(
                f"camera source {self.name!r}: {exc}; give the serial as genicam:<serial>"
            ) from None
        nodes = self._acquirer.remote_device.node_map
        settings: list[tuple[str, object]] = [("PixelFormat", "Mono8")]
        if exposure_us:
            settings += [("ExposureAuto", "Off"), ("ExposureTime", float(exposure_us))]
        settings += [("AcquisitionFrameRateEnable", True), ("AcquisitionFrameRate", float(fps))]
        if roi:
            settings += [
                ("OffsetX", 0),
                ("OffsetY", 0),
                ("Width", roi[2]),
                ("Height", roi[3]),
                ("OffsetX", roi[0]),
                ("OffsetY", roi[1]),
            ]
        for feature, value in settings:
            try:
                getattr(nodes, feature).value = value
            except Exception as exc:  # genicam raises its own types for absent or read-only features
                self.close()
                raise CameraError(
                    f"camera source {self.name!r}: cannot set {feature} = {value!r} ({exc}); "
                    "change [camera] in the rig file"
                ) from None
        self._offset = (roi[0], roi[1]) if roi else (0, 0)
        self._acquirer.start()

    def read(self) -> tuple[np.ndarray, int, int] | None:
        try:
            with self._acquirer.fetch(timeout=READ_TIMEOUT_S) as buffer:
                component = buffer.payload.components[0]
                pixels = component.data.reshape(component.height, component.width).copy()
        except Exception as exc:  # harvesters' timeout and transport errors
            raise CameraError(
                f"camera source {self.name!r}: no frame ({exc}); check the camera and restart"
            ) from None
        return pixels, *self._offset

    def close(self) -> None:
        try:
            self._acquirer.stop()
            self._acquirer.destroy()
        finally:
            self._harvester.reset()


def gentl_producers() -> list[str]:
    """GenTL producer files in the directories of $GENICAM_GENTL64_PATH (the GenICam standard variable)."""
    dirs = [d for d in os.environ.get("GENICAM_GENTL64_PATH", "").split(os.pathsep) if d]
    return sorted(p for d in dirs for p in glob.glob(os.path.join(d, "*.cti")))


def source_problem(camera) -> str:
    """Why the [camera] source cannot be reached, checked without opening the device ("" if it can)."""
    kind, _, arg = camera.source.partition(":")
    if kind == "sim":
        return (
            "'sim' on a real rig: no node publishes frames; set the real source, or run "
            "`cellbot up --sim-camera` for a simulated camera"
        )
    if kind == "opencv":
        device = arg or "0"
        if device.isdigit() and not Path(f"/dev/video{device}").exists():
            return f"opencv:{device}: /dev/video{device} does not exist; connect the camera or give its index"
        return ""
    if kind == "file" and arg:
        found = glob.glob(arg) if any(ch in arg for ch in "*?[") else [arg] if Path(arg).is_file() else []
        return "" if found else f"file:{arg}: no such file; give a video file or a glob of image files"
    if kind == "genicam":
        try:
            import harvesters  # noqa: F401
        except ImportError:
            return "genicam needs the harvesters package: pip install 'cellbot[genicam]'"
        producers = [camera.cti_file] if camera.cti_file else gentl_producers()
        if not producers or not all(Path(p).is_file() for p in producers):
            return (
                "genicam: no GenTL producer (.cti) found; install the camera maker's SDK (FLIR: Spinnaker), "
                "set [camera] cti_file or $GENICAM_GENTL64_PATH"
            )
        return ""
    return (
        f"{camera.source!r} is not one of sim, opencv:<index or url>, genicam[:<serial>], "
        "file:<video or image glob>"
    )


def open_source(camera):
    """The frame source named by a [camera] section (cellbot.settings.CameraSettings)."""
    kind, _, arg = camera.source.partition(":")
    if kind == "sim":
        raise CameraError(
            "camera source 'sim': the simulator publishes frames on camera/frame itself, so the camera "
            "node does not run on a simulated rig; for a real camera set [camera] source"
        )
    if kind == "opencv":
        return OpenCvSource(arg or "0", camera.fps, camera.exposure_us, camera.roi)
    if kind == "file" and arg:
        return FileSource(arg, camera.fps, camera.roi)
    if kind == "genicam":
        return GenicamSource(arg, camera.fps, camera.exposure_us, camera.roi, camera.cti_file)
    raise CameraError(
        f"camera source {camera.source!r} is not one of sim, opencv:<index or url>, "
        "genicam[:<serial>], file:<video or image glob>; fix [camera] source in the rig file"
    )


def to_gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def crop(image: np.ndarray, roi: list[int]) -> tuple[np.ndarray, int, int]:
    """The [x, y, width, height] region of a full frame (all of it when roi is empty), with its offset."""
    if not roi:
        return image, 0, 0
    x, y, w, h = roi
    if x + w > image.shape[1] or y + h > image.shape[0]:
        raise CameraError(
            f"camera roi {roi} does not fit the {image.shape[1]} x {image.shape[0]} frame; "
            "fix [camera] roi in the rig file"
        )
    return image[y : y + h, x : x + w], x, y


class InlineVision:
    """Vision and the estimator on each frame as captured, in the camera's process (the state is
    published first: it is what the controller waits for); `process` says whether the frame itself
    is due on camera/frame (at most frames_fps)."""

    def __init__(self, rig, bus):
        self.vision = VisionService(rig, bus)
        self.estimator = EstimatorService(rig, bus)
        self._frame_period_ns = int(1e9 / rig.camera.frames_fps)
        self._frame_sent_ns: int | None = None
        self.captured = 0  # frames so far (a Detection's frame_seq)

    def process(self, frame: Frame) -> bool:
        self.vision.serve_requests()
        detection = self.vision.detect(frame)
        self.estimator.process(detection)
        self.vision.publisher.put(detection)
        self.vision.publish_obstacles_when_due(frame, detection)
        if self._frame_sent_ns is not None and frame.t_ns - self._frame_sent_ns < self._frame_period_ns:
            return False
        self._frame_sent_ns = frame.t_ns
        return True


class CameraNode(Node):
    NAME = "camera"

    def setup(self) -> None:
        camera = self.rig.camera
        self.inline = InlineVision(self.rig, self.bus) if camera.inline_vision else None
        try:
            self.window = None if self.inline else TrackingWindow.from_settings(camera, self.rig.vision)
        except ValueError as exc:
            raise CameraError(f"{exc} (fix the rig file)") from None
        self.source = open_source(camera)
        self.publisher = self.bus.publisher(Frame)
        self.detections = self.bus.subscribe(Detection, newest_only=True) if self.window else None
        self.detail = self.source.name

    def step(self) -> None:
        got = self.source.read()
        if got is None:
            self.detail = f"{self.source.name}: end of file"
            self.stopping.set()
            return
        if self.inline is not None:
            self.inline.captured += 1
            frame = Frame(self.bus.clock_ns(), self.inline.captured, *got)
            if self.inline.process(frame):
                self.publisher.put(frame)
            self.detail = f"{self.source.name}; vision {self.inline.vision.detail}"
            return
        t_ns = self.bus.clock_ns()
        pixels, roi_x, roi_y = got
        if self.window is not None and self.detections is not None:
            detection = self.detections.get(0)
            if detection is not None:
                self.window.observe(detection.found, detection.x_px, detection.y_px)
            pixels, roi_x, roi_y = self.window.cut(pixels, roi_x, roi_y)
        self.publisher.put(Frame(t_ns, 0, pixels, roi_x, roi_y))

    def teardown(self) -> None:
        source = getattr(self, "source", None)
        if source is not None:
            source.close()
