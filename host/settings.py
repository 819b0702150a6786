"""The rig file's sections: every setting of every node, defined once, with its default, unit, bounds and doc.

A core's own configuration reads these definitions (`same_as`, `default_of`, `check_as` in
settings_file.py) instead of repeating them, so the rig file, the cores and the dashboard's tuning
cannot disagree. cellbot.rig assembles them into a rig file (RigConfig); the cores import this
module, never the rig (which carries the bus's settings).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from . import protocol
from .settings_file import setting

MPC_MODES = ("none", "gp_constant", "gp_along_horizon", "gp_tabulated")
SET_ROLLING_MAX_HZ = next(f.max for f in protocol.SetRolling.DEF.fields if f.name == "frequency_hz")


@dataclass
class SerialSettings:
    """The link node's port (host/nodes/link.py). $CELLBOT_SERIAL_PORT, when set, overrides `port`."""

    port: str = setting(
        "", "e.g. /dev/ttyACM0; empty on a simulated rig (`cellbot up` hands the simulator's pty over)"
    )
    baud: int = setting(500000, "line rate (baud)", minimum=1)
    reply_timeout_ms: int = setting(
        50, "SPEC section 8: no answer within this counts as lost (resent once)", minimum=1, maximum=1000
    )
    heartbeat_ms: int = setting(
        100, "HEARTBEAT while a command is held; the link uses at most watchdog / 3", minimum=10, maximum=1000
    )
    allow_definitions_mismatch: bool = setting(
        False, "drive a driver built from other message definitions (SPEC 9)"
    )


@dataclass
class CameraSettings:
    """Where frames come from. "sim": the simulator publishes them itself (no camera node)."""

    source: str = setting(
        "sim", "sim | opencv:<index or url> | genicam[:<serial>] | file:<video, or image glob>"
    )
    fps: float = setting(
        10.0, "frame rate asked of the camera; a file is replayed at this rate", above=0.0, maximum=1000.0
    )
    exposure_us: float = setting(0.0, "exposure (us); 0 keeps the camera's setting", minimum=0.0)
    roi: list[int] = setting([], "[x, y, width, height] on the sensor, empty for all of it")
    cti_file: str = setting("", "genicam: the GenTL producer (.cti); empty: search $GENICAM_GENTL64_PATH")
    track_window_px: int = setting(
        0,
        "once vision tracks the cellbot, send only a window of this side around it (host/vision/tracking_window.py; "
        "also the simulator's frames; not with inline_vision, where no frame crosses to vision): 0 always sends "
        "whole frames; at least vision.roi_px, 2 x roi_px leaves room",
        minimum=0,
    )
    full_frame_every: int = setting(
        10, "with a track window: every this many frames a whole one (dashboard, overview)", minimum=1
    )
    inline_vision: bool = setting(
        True,
        "run vision and the estimator inside the camera process, so only detections and states leave it "
        "(a 5 MB frame never crosses processes on the control path); false: the vision and estimator nodes",
    )
    frames_fps: float = setting(
        5.0,
        "with inline_vision: whole frames on camera/frame at most this often (dashboard, recorder)",
        above=0.0,
        maximum=1000.0,
    )

    def check(self) -> None:
        if 0 < self.track_window_px < 16:
            raise ValueError("need track_window_px 0 (off) or >= 16, and full_frame_every >= 1")
        if self.roi and (len(self.roi) != 4 or min(self.roi[:2]) < 0 or min(self.roi[2:]) <= 0):
            raise ValueError("roi is [x, y, width, height] with x, y >= 0 and width, height > 0, or empty")


@dataclass
class DetectorSettings:
    """The dark-blob detector (host/vision/blobs.py), the part of [vision] the dashboard tunes; areas in
    full-resolution pixels."""

    threshold: int = setting(
        0, "gray level below which a pixel is robot; 0: automatic, see dark_contrast", minimum=0, maximum=255
    )
    dark_contrast: float = setting(
        0.3,
        "automatic threshold: darker than (1 - this) x the local mean brightness",
        above=0.0,
        maximum=0.999,
    )
    blur_px: int = setting(5, "Gaussian kernel side before thresholding (odd); 0 or 1: no blur", minimum=0)
    min_area_px: int = setting(20, "smallest blob that counts as the cellbot (px)", minimum=1)
    max_area_px: int = setting(5000, "largest blob that counts as the cellbot (px)", minimum=2)

    def check(self) -> None:
        if self.blur_px > 1 and self.blur_px % 2 == 0:
            raise ValueError("blur_px is an odd kernel side, or 0 for no blur")
        if not self.min_area_px < self.max_area_px:
            raise ValueError("need 0 < min_area_px < max_area_px")


@dataclass
class VisionSettings(DetectorSettings):
    """The dark-blob tracker (host/vision/tracker.py): the detector's settings and the tracking window's."""

    roi_px: int = setting(256, "side of the tracking window around the last position", minimum=16)
    association_radius_px: float = setting(
        24.0,
        "in the window, the best blob this near the last position is taken, the nearest one when none is "
        "(px; a cellbot moves a few px a frame, and a faint blob it passes must not keep the track)",
        minimum=0.0,
    )
    reacquire_after_frames: int = setting(3, "full-frame search after this many misses in the ROI", minimum=0)
    acquire_downscale: int = setting(
        4, "full-frame search on a frame this many times smaller (keep < robot diameter / 2)", minimum=1
    )


@dataclass
class ObstacleSettings:
    """Obstacles seen in whole frames (host/vision/obstacles.py): other cells and debris, kept out of."""

    min_radius_um: float = setting(2.0, "smaller dark specks are not obstacles (um)", above=0.0)
    max_radius_um: float = setting(
        30.0,
        "larger dark regions are not obstacles: the background estimate spans 4 of these (um)",
        above=0.0,
    )
    contrast: float = setting(
        0.06,
        "a pixel this much darker than the background (fraction) is inside an obstacle",
        above=0.0,
        maximum=0.9,
    )
    halo_um: float = setting(
        1.5, "a cell's bright halo beyond its darker interior, counted as part of it (um)", minimum=0.0
    )
    downscale: int = setting(2, "search a frame this many times smaller", minimum=1, maximum=16)
    publish_period_s: float = setting(
        5.0, "vision publishes the obstacles of a whole frame at most this often (s); 0: never", minimum=0.0
    )

    def check(self) -> None:
        if not self.min_radius_um < self.max_radius_um:
            raise ValueError("min_radius_um must be below max_radius_um")


@dataclass
class CalibrationSettings:
    """Pixel -> stage: stage_um = um_per_px * R(rotation_deg) * (x - x0, y0 - y if flip_y else y - y0)."""

    um_per_px: float = setting(1.0, "image scale (um/px)", above=0.0)
    flip_y: bool = setting(True, "image y points down, stage y up")
    rotation_deg: float = setting(
        0.0, "stage axes relative to the image axes, counter-clockwise (deg)", minimum=-360.0, maximum=360.0
    )
    origin_px: list[float] = setting([0.0, 0.0], "image (x0, y0) of the stage origin (px)")

    def check(self) -> None:
        if len(self.origin_px) != 2:
            raise ValueError("origin_px is [x, y] in pixels")


@dataclass
class EstimatorSettings:
    """Causal Savitzky-Golay velocity on the last `window` detections (host/estimation.py)."""

    window: int = setting(7, "detections in the fit (>= polyorder + 2)", minimum=3, maximum=1000)
    polyorder: int = setting(2, "order of the fitted polynomial", minimum=1, maximum=10)
    max_gap_s: float = setting(1.0, "a longer gap between detections starts a new window (s)", above=0.0)

    def check(self) -> None:
        if self.window < self.polyorder + 2:
            raise ValueError("need polyorder >= 1 and window >= polyorder + 2")


@dataclass
class ControlSettings:
    """The MPC of the paper; defaults are the paper's values, but for the mode (docs/campaign.md)."""

    mode: str = setting(
        "gp_tabulated",
        "how the MPC uses the GP: none (naive), gp_constant (the paper's, held constant over the horizon), "
        "gp_along_horizon, gp_tabulated (along the horizon from a table: the default, the best median "
        "over the campaigns; it still loses to naive on a few scenarios, docs/campaign.md)",
        choices=MPC_MODES,
    )
    dt_s: float = setting(0.1, "control period (s)", minimum=0.02, maximum=10.0)
    horizon: int = setting(4, "predicted steps", minimum=1, maximum=100)
    gamma: float = setting(0.85, "discount of later steps", above=0.0, maximum=1.0)
    q: float = setting(1.0, "position weight (1/um^2)", minimum=0.0)
    r: float = setting(0.01, "control weight (1/Hz^2)", minimum=0.0)
    f_max_hz: float = setting(
        5.0,
        "the rig's field rotation limit (Hz); the driver's and the model's limits may lower it "
        "(cellbot.control.frequency_limit, docs/safety.md)",
        above=0.0,
        maximum=SET_ROLLING_MAX_HZ,
    )
    amplitude: float = setting(1.0, "field amplitude (fraction of full scale)", above=0.0, maximum=1.0)
    model: str = setting("", "model file; empty: no model yet (the controller refuses to run closed loop)")
    fallback_lag_s: float = setting(
        0.1,
        "command-to-motion lag a fit uses when its data are too fragmented to estimate it (s)",
        minimum=0.0,
        maximum=2.0,
    )
    script: str = setting(
        "", 'play a command script instead of closed loop: "circular" or a script TOML (no model needed)'
    )
    online: bool = setting(
        False, "track/iterate learn the GP during the run (--online/--no-online override it)"
    )
    robot_radius_um: float = setting(
        10.0,
        "the cellbot's outline around the tracked robot (the carrying cell's "
        "radius plus the robot's offset in it), kept clear of obstacles (um)",
        minimum=0.0,
        maximum=1000.0,
    )
    keep_out_probability: float = setting(
        0.95, "chance constraints: each keep-out zone holds with this probability", minimum=0.5, maximum=0.999
    )


@dataclass
class WorkspaceSettings:
    """Where the cellbot may be driven (stage um): a reference, path or goal outside is refused before moving."""

    x_um: list[float] = setting(
        [-1000.0, 1000.0], "[min, max] stage x (um); keep it inside the camera's view"
    )
    y_um: list[float] = setting([-1000.0, 1000.0], "[min, max] stage y (um)")

    def check(self) -> None:
        for name, pair in (("x_um", self.x_um), ("y_um", self.y_um)):
            if len(pair) != 2 or not pair[0] < pair[1]:
                raise ValueError(f"{name} = {pair}; give [min, max] in um with min < max")

    def too_small_for(self, points_um) -> str:
        """'' when the points' extent fits the workspace wherever they start; else what does not fit."""
        span = np.ptp(np.asarray(points_um, dtype=float), axis=0)
        room = (self.x_um[1] - self.x_um[0], self.y_um[1] - self.y_um[0])
        if span[0] > room[0] or span[1] > room[1]:
            return (
                f"it spans {span[0]:.4g} x {span[1]:.4g} um, more than the workspace's {room[0]:g} x "
                f"{room[1]:g} um (rig file [workspace])"
            )
        return ""

    def outside(self, points_um) -> str:
        """'' when every (x, y) point is inside; else which point is outside, for an error message."""
        for x, y in points_um:
            if not (self.x_um[0] <= x <= self.x_um[1] and self.y_um[0] <= y <= self.y_um[1]):
                return (
                    f"it reaches ({x:.4g}, {y:.4g}) um, outside the workspace x {self.x_um}, y {self.y_um} um "
                    "(rig file [workspace])"
                )
        return ""


@dataclass
class SafetySettings:
    """Safe-stop rules of the supervisor, the link and the controller's runaway guard; field off is the safe state."""

    on_vision_lost: Literal["stop", "hold"] = setting("stop", "stop: field off when vision loses the cellbot")
    vision_lost_frames: int = setting(5, "frames without the cellbot that count as vision lost", minimum=1)
    node_silent_ms: int = setting(500, "a node without heartbeat this long counts as dead", minimum=100)
    command_stale_ms: int = setting(
        300, "the link stops the field when no command is newer than this", minimum=20
    )
    detection_timeout_ms: int = setting(
        500,
        "no detection this long (camera frames stopped) counts as vision lost (longer than a frame period)",
        minimum=100,
    )
    runaway_distance_um: float = setting(
        200.0,
        "a tracking job stops the field when the cellbot is farther than this from the reference",
        above=0.0,
    )
    runaway_away_s: float = setting(
        3.0,
        "... or when it moves away from the reference this long while the model predicts it approaches (s)",
        above=0.0,
    )


@dataclass
class SimSettings:
    scenario: str = setting("", "scenario TOML; empty for the default scenario")
    firmware: Literal["python", "avr"] = setting("python", "firmware back end of the simulator")


@dataclass
class RecorderSettings:
    """The MCAP log of every topic (host/nodes/recorder.py); a SIGKILL loses at most flush_ms of it.

    Below min_free_mb of free disk the recorder stops recording (never the rig) and warns."""

    directory: str = setting("runs", "relative to the working directory of `cellbot up`")
    flush_ms: int = setting(500, "a crash loses at most this much of the log", minimum=10, maximum=1000)
    frame_rate_hz: float = setting(
        1.0,
        "camera frames kept at most this often (a full frame is 5 MB); 0: no frames",
        minimum=0.0,
        maximum=1000.0,
    )
    min_free_mb: int = setting(
        500, "stop recording when the log's disk has less free space than this", minimum=0
    )


@dataclass
class SupervisorSettings:
    """What `cellbot up` starts (host/supervisor.py): node names of host/nodes NODES, in start order."""

    nodes: list[str] = field(
        default_factory=lambda: ["recorder", "link", "vision", "estimator", "controller"]
    )
    status_period_ms: int = setting(
        100, "SupervisorStatus (and a repeated stop while unsafe) this often", minimum=10, maximum=1000
    )
    clock: Literal["wall", "simulated"] = setting(
        "wall",
        "wall: every node on monotonic time; simulated (a simulated rig only): the supervisor, the "
        "simulator and the nodes on the control path run on the simulator's clock on the bus, in lockstep "
        "(a loaded machine runs the same steps, only slower; time stands still while the controller has "
        "nothing to do; docs/simulated-clock.md)",
    )
    realtime: list[str] = setting(
        ["link", "controller", "camera"],
        "nodes on the control path, most urgent first, asked to run at real-time priority (SCHED_FIFO, "
        "else nice -10; `cellbot status` says what each got); the supervisor, the bus router, asks for it "
        "too unless empty",
    )
    realtime_priority: int = setting(
        20,
        "SCHED_FIFO priority of the supervisor and the first realtime node; each next node one less",
        minimum=10,
        maximum=99,
    )

    @property
    def asks_realtime(self) -> bool:
        """Whether the supervisor and its realtime nodes ask for real-time priority: not on the
        simulated clock, where no wall-clock deadline exists and nodes in lockstep keep the CPU busy
        (at SCHED_FIFO they would starve the wall-clock nodes and the bus's keep-alives)."""
        return bool(self.realtime) and self.clock == "wall"

    def priority_of(self, node: str) -> int | None:
        """The SCHED_FIFO priority the supervisor asks for this node (None: not a real-time node)."""
        if node not in self.realtime or not self.asks_realtime:
            return None
        return self.realtime_priority - self.realtime.index(node)

    def check(self) -> None:
        if len(set(self.nodes)) != len(self.nodes):
            raise ValueError("nodes must not repeat")


@dataclass
class DashboardSettings:
    """The browser live view and control panel (host/dashboard/), a node `cellbot up` starts when enabled.

    Bound to loopback by default. Any other bind address (e.g. 0.0.0.0 for a laptop on the lab
    network) needs `token`: requests from anywhere but 127.0.0.1 / ::1 must present it.
    """

    enabled: bool = False  # `cellbot up` starts the `dashboard` node (and watches it like any node)
    bind: str = "127.0.0.1"
    port: int = setting(8470, "TCP port (0: any free port)", minimum=0, maximum=65535)
    token: str = setting("", "access token: required from any client other than 127.0.0.1 / ::1")
    allowed_hosts: list[str] = setting(
        [],
        "names browsers may use besides loopback, the bind address and (for 0.0.0.0) the machine's own names, "
        'e.g. ["rigpc.lab.example"]: a request whose Host header names anything else is refused',
    )
    stream_fps: float = setting(5.0, "camera images sent to each browser per second", above=0.0, maximum=30.0)
    stream_width_px: int = setting(640, "the live image is downscaled to this width", minimum=64)
    jpeg_quality: int = setting(70, "JPEG quality of the live image", minimum=1, maximum=100)
    zoom_px: int = setting(
        128, "side of the zoomed window around the cellbot (full-resolution px)", minimum=16
    )
    trail_points: int = setting(600, "how many past positions the trail and the error plot keep", minimum=2)
    directory: str = setting(
        "runs", "session videos and workflow run logs started from the page (relative to the cwd)"
    )
    obstacles: str = setting(
        "",
        "obstacle file the page draws and every goto from it avoids (CSV x_um,y_um,radius_um, or TOML "
        "[[circle]] / [[polygon]]; empty: none)",
    )

    def check(self) -> None:
        if self.bind not in ("127.0.0.1", "::1", "localhost") and not self.token:
            raise ValueError(
                f"bind = {self.bind!r} serves other machines: set token (a long random string) "
                "or bind to 127.0.0.1"
            )
