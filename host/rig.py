"""The rig file: one TOML per rig, every setting of every node with its default here.

`host/rigs/sim.toml` is the simulated rig (the default of every command);
`host/rigs/lab-example.toml` is a starting point for a real one. A section missing
from the file takes the defaults below; an unknown key is an error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from .bus.config import BusConfig
from .settings_file import SettingsError, from_table, read_toml

RIGS_DIR = Path(__file__).resolve().parent / "rigs"
DEFAULT_RIG = RIGS_DIR / "sim.toml"


@dataclass
class SerialSettings:
    """The link node's port (host/nodes/link.py). $CELLBOT_SERIAL_PORT, when set, overrides `port`."""

    port: str = ""  # e.g. /dev/ttyACM0; empty on a simulated rig (`cellbot up` hands the simulator's pty over)
    baud: int = 500000
    reply_timeout_ms: int = 50  # SPEC section 8: no answer within this counts as lost (resent once)
    heartbeat_ms: int = 100  # HEARTBEAT while a command is held; the link uses at most watchdog / 3
    allow_definitions_mismatch: bool = False  # drive a driver built from other message definitions (SPEC 9)

    def check(self) -> None:
        if self.baud <= 0:
            raise ValueError("baud must be positive")
        if not 1 <= self.reply_timeout_ms <= 1000 or not 10 <= self.heartbeat_ms <= 1000:
            raise ValueError("need 1 <= reply_timeout_ms <= 1000 and 10 <= heartbeat_ms <= 1000")


@dataclass
class CameraSettings:
    """Where frames come from. "sim": the simulator publishes them itself (no camera node)."""

    source: str = "sim"  # sim | opencv:<index or url> | genicam[:<serial>] | file:<video, or image glob>
    fps: float = 10.0  # frame rate asked of the camera; a file is replayed at this rate
    exposure_us: float = 0.0  # 0 keeps the camera's setting
    roi: list[int] = field(default_factory=list)  # [x, y, width, height] on the sensor, empty for all of it
    cti_file: str = ""  # genicam: the GenTL producer (.cti); empty: search $GENICAM_GENTL64_PATH
    # Once vision tracks the cellbot, send only a window of this side around it (host/vision/tracking_window.py;
    # also the simulator's frames): 0 always sends whole frames. At least vision.roi_px; 2 x roi_px leaves room.
    track_window_px: int = 0
    full_frame_every: int = 10  # with a track window: every this many frames a whole one (dashboard, overview)

    def check(self) -> None:
        if self.fps <= 0:
            raise ValueError("fps must be positive")
        if self.track_window_px < 0 or 0 < self.track_window_px < 16 or self.full_frame_every < 1:
            raise ValueError("need track_window_px 0 (off) or >= 16, and full_frame_every >= 1")
        if self.exposure_us < 0:
            raise ValueError("exposure_us must be >= 0 (0 keeps the camera's setting)")
        if self.roi and (len(self.roi) != 4 or min(self.roi[:2]) < 0 or min(self.roi[2:]) <= 0):
            raise ValueError("roi is [x, y, width, height] with x, y >= 0 and width, height > 0, or empty")


@dataclass
class VisionSettings:
    """The dark-blob tracker (host/vision/tracker.py); areas are in full-resolution pixels."""

    threshold: int = 0  # gray level below which a pixel is robot; 0: automatic, see dark_contrast
    dark_contrast: float = 0.3  # automatic threshold: darker than (1 - this) x the local mean brightness
    blur_px: int = 5  # Gaussian kernel side before thresholding (odd); 0 or 1: no blur
    min_area_px: int = 20
    max_area_px: int = 5000
    roi_px: int = 256  # side of the tracking window around the last position
    reacquire_after_frames: int = 3  # full-frame search after this many misses in the ROI
    acquire_downscale: int = 4  # full-frame search on a frame this many times smaller (keep < robot diameter / 2)

    def check(self) -> None:
        if not 0 <= self.threshold <= 255:
            raise ValueError("threshold is a gray level 0..255 (0 = automatic)")
        if not 0 < self.dark_contrast < 1:
            raise ValueError("dark_contrast is a fraction between 0 and 1")
        if self.blur_px < 0 or (self.blur_px > 1 and self.blur_px % 2 == 0):
            raise ValueError("blur_px is an odd kernel side, or 0 for no blur")
        if not 0 < self.min_area_px < self.max_area_px:
            raise ValueError("need 0 < min_area_px < max_area_px")
        if self.roi_px < 16:
            raise ValueError("roi_px must be at least 16")
        if self.reacquire_after_frames < 0 or self.acquire_downscale < 1:
            raise ValueError("need reacquire_after_frames >= 0 and acquire_downscale >= 1")


@dataclass
class CalibrationSettings:
    """Pixel -> stage: stage_um = um_per_px * R(rotation_deg) * (x - x0, y0 - y if flip_y else y - y0)."""

    um_per_px: float = 1.0
    flip_y: bool = True  # image y points down, stage y up
    rotation_deg: float = 0.0  # stage axes relative to the image axes, counter-clockwise
    origin_px: list[float] = field(default_factory=lambda: [0.0, 0.0])  # image (x0, y0) of the stage origin

    def check(self) -> None:
        if not (self.um_per_px > 0 and math.isfinite(self.um_per_px)):
            raise ValueError("um_per_px must be a positive number")
        if len(self.origin_px) != 2 or not all(map(math.isfinite, self.origin_px + [self.rotation_deg])):
            raise ValueError("origin_px is [x, y] in pixels and rotation_deg a finite number")


@dataclass
class EstimatorSettings:
    """Causal Savitzky-Golay velocity on the last `window` detections (host/estimation.py)."""

    window: int = 7  # detections in the fit
    polyorder: int = 2
    max_gap_s: float = 1.0  # a longer gap between detections starts a new window

    def check(self) -> None:
        if self.polyorder < 1 or self.window < self.polyorder + 2:
            raise ValueError("need polyorder >= 1 and window >= polyorder + 2")
        if not self.max_gap_s > 0:
            raise ValueError("max_gap_s must be positive")


@dataclass
class ControlSettings:
    """The MPC of the paper; defaults are the paper's values."""

    mode: Literal["none", "gp_constant", "gp_along_horizon"] = "gp_constant"
    dt_s: float = 0.1
    horizon: int = 4
    gamma: float = 0.85
    q: float = 1.0
    r: float = 0.01
    f_max_hz: float = 5.0
    amplitude: float = 1.0
    model: str = ""  # model file; empty: no model yet (the controller refuses to run closed loop)
    script: str = ""  # play a command script instead of closed loop: "circular" or a script TOML (no model needed)

    def check(self) -> None:
        if self.dt_s <= 0 or self.horizon < 1 or not 0 < self.gamma <= 1:
            raise ValueError("need dt_s > 0, horizon >= 1, 0 < gamma <= 1")
        if not 0 < self.f_max_hz <= 100 or not 0 < self.amplitude <= 1:
            raise ValueError("need 0 < f_max_hz <= 100 and 0 < amplitude <= 1")


@dataclass
class SafetySettings:
    """Safe-stop rules of the supervisor and the link; field off is the safe state."""

    on_vision_lost: Literal["stop", "hold"] = "stop"
    vision_lost_frames: int = 5
    node_silent_ms: int = 500  # a node without heartbeat this long counts as dead
    command_stale_ms: int = 300  # the link stops the field when no command is newer than this
    detection_timeout_ms: int = 500  # no detection this long (camera frames stopped) counts as vision lost

    def check(self) -> None:
        if self.vision_lost_frames < 1 or self.node_silent_ms < 100 or self.command_stale_ms < 20:
            raise ValueError("need vision_lost_frames >= 1, node_silent_ms >= 100 and command_stale_ms >= 20")
        if self.detection_timeout_ms < 100:
            raise ValueError("detection_timeout_ms must be >= 100 (longer than a frame period)")


@dataclass
class SimSettings:
    scenario: str = ""  # scenario TOML; empty for the default scenario
    firmware: Literal["python", "avr"] = "python"


@dataclass
class RecorderSettings:
    """The MCAP log of every topic (host/nodes/recorder.py); a SIGKILL loses at most flush_ms of it.

    Below min_free_mb of free disk the recorder stops recording (never the rig) and warns."""

    directory: str = "runs"  # relative to the working directory of `cellbot up`
    flush_ms: int = 500
    frame_rate_hz: float = 1.0  # camera frames kept at most this often (a full frame is 5 MB); 0: no frames
    min_free_mb: int = 500  # stop recording when the log's disk has less free space than this

    def check(self) -> None:
        if not 10 <= self.flush_ms <= 1000:
            raise ValueError("flush_ms must be 10..1000 (a crash loses at most this much of the log)")
        if not 0 <= self.frame_rate_hz <= 1000:
            raise ValueError("frame_rate_hz must be 0..1000 (0 records no frames)")
        if self.min_free_mb < 0:
            raise ValueError("min_free_mb must be >= 0")


@dataclass
class SupervisorSettings:
    """What `cellbot up` starts (host/supervisor.py): node names of host/nodes NODES, in start order."""

    nodes: list[str] = field(default_factory=lambda: ["recorder", "link", "vision", "estimator", "controller"])
    status_period_ms: int = 100  # SupervisorStatus (and a repeated stop while unsafe) this often

    def check(self) -> None:
        if len(set(self.nodes)) != len(self.nodes) or not 10 <= self.status_period_ms <= 1000:
            raise ValueError("nodes must not repeat, and status_period_ms must be 10..1000")


@dataclass
class DashboardSettings:
    """The browser live view and control panel (host/dashboard/), a node `cellbot up` starts when enabled.

    Bound to loopback by default. Any other bind address (e.g. 0.0.0.0 for a laptop on the lab
    network) needs `token`: requests from anywhere but 127.0.0.1 / ::1 must present it.
    """

    enabled: bool = False  # `cellbot up` starts the `dashboard` node (and watches it like any node)
    bind: str = "127.0.0.1"
    port: int = 8470
    token: str = ""  # access token: required from any client other than 127.0.0.1 / ::1
    # names browsers may use besides loopback, the bind address and (for 0.0.0.0) the machine's own
    # names, e.g. ["rigpc.lab.example"]: a request whose Host header names anything else is refused
    allowed_hosts: list[str] = field(default_factory=list)
    stream_fps: float = 5.0  # camera images sent to each browser per second
    stream_width_px: int = 640  # the live image is downscaled to this width
    jpeg_quality: int = 70  # 1..100
    zoom_px: int = 128  # side of the zoomed window around the cellbot (full-resolution px)
    trail_points: int = 600  # how many past positions the trail and the error plot keep
    directory: str = "runs"  # session videos and workflow run logs started from the page (relative to the cwd)

    def check(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ValueError("port is 0..65535 (0: any free port)")
        if not 0 < self.stream_fps <= 30 or self.stream_width_px < 64 or not 1 <= self.jpeg_quality <= 100:
            raise ValueError("need 0 < stream_fps <= 30, stream_width_px >= 64 and jpeg_quality 1..100")
        if self.zoom_px < 16 or self.trail_points < 2:
            raise ValueError("need zoom_px >= 16 and trail_points >= 2")
        if self.bind not in ("127.0.0.1", "::1", "localhost") and not self.token:
            raise ValueError(f"bind = {self.bind!r} serves other machines: set token (a long random string) "
                             "or bind to 127.0.0.1")


@dataclass
class RigConfig:
    name: str = "sim"
    simulated: bool = True
    bus: BusConfig = field(default_factory=BusConfig)
    serial: SerialSettings = field(default_factory=SerialSettings)
    camera: CameraSettings = field(default_factory=CameraSettings)
    vision: VisionSettings = field(default_factory=VisionSettings)
    calibration: CalibrationSettings = field(default_factory=CalibrationSettings)
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    control: ControlSettings = field(default_factory=ControlSettings)
    safety: SafetySettings = field(default_factory=SafetySettings)
    sim: SimSettings = field(default_factory=SimSettings)
    recorder: RecorderSettings = field(default_factory=RecorderSettings)
    supervisor: SupervisorSettings = field(default_factory=SupervisorSettings)
    dashboard: DashboardSettings = field(default_factory=DashboardSettings)
    source: str = ""  # the file it came from

    def check(self) -> None:
        if not self.name.replace("-", "").replace("_", "").isalnum():
            raise ValueError("name may hold letters, digits, - and _ only (it is part of bus keys)")


def load_rig(path: str | Path | None = None) -> RigConfig:
    """Load a rig file (the simulated rig when None); errors name the file and field."""
    path = Path(path) if path else DEFAULT_RIG
    table = read_toml(path)
    table.setdefault("bus", {})
    rig = from_table(RigConfig, {**table, "source": str(path)}, f"{path}:")
    rig.bus.rig = rig.name
    return rig


__all__ = ["RigConfig", "load_rig", "SettingsError", "DEFAULT_RIG"]
