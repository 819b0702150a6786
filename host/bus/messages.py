"""Every message that travels on the bus, defined once with its encoding.

Small messages are JSON objects (readable in any MCAP/Foxglove viewer and from
any language: standard JSON, so a NaN travels as null and decodes back to NaN in
a float field); camera frames are a fixed binary header followed by the raw
pixels, so a 5 MB frame is never copied through a text encoder. Every message
carries `t_ns` (host monotonic time, or simulated time in lockstep) and `seq`
(per publisher, +1 per message). The topic a type travels on is `TOPIC`, below
`cellbot/<rig>/`.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field, fields
from functools import cache
from typing import Any, ClassVar

import numpy as np

SCHEMA_VERSION = 1


class BusMessageError(ValueError):
    """A payload that is not a valid message of the expected type."""


@dataclass
class BusMessage:
    """Base: JSON encoding of all dataclass fields plus the schema version."""

    TOPIC: ClassVar[str] = ""
    t_ns: int = 0
    seq: int = 0

    def encode(self) -> bytes:
        # the fields themselves, a NaN or infinity as null (standard JSON has no NaN); not `asdict`, whose
        # deep copy and a second pass for a NaN took a third of a small message's hop
        data: dict[str, Any] = {"v": SCHEMA_VERSION}
        for name in _ordered_names(type(self)):  # type: ignore[arg-type]
            data[name] = _nan_to_null(getattr(self, name))
        return json.dumps(data, separators=(",", ":"), allow_nan=False).encode()

    @classmethod
    def decode(cls, payload: bytes):
        try:
            data = json.loads(payload)
            if data.pop("v", None) != SCHEMA_VERSION:
                raise BusMessageError(f"{cls.__name__}: schema version is not {SCHEMA_VERSION}")
            # (mypy takes a dataclass's class object for unhashable: it is hashable, as every class)
            floats = _float_fields(cls)  # type: ignore[arg-type]
            names = _field_names(cls)  # type: ignore[arg-type]
            values: dict[str, Any] = {
                k: math.nan if v is None and k in floats else v for k, v in data.items() if k in names
            }
            return cls(**values)
        except (ValueError, TypeError, AttributeError) as exc:
            raise BusMessageError(f"{cls.__name__}: bad payload ({exc})") from None


@cache
def _ordered_names(cls) -> tuple[str, ...]:
    return tuple(f.name for f in fields(cls))


@cache
def _field_names(cls) -> frozenset:
    return frozenset(_ordered_names(cls))


@cache
def _float_fields(cls) -> frozenset:
    """Fields annotated plain `float` (annotations are strings here): null in them means NaN."""
    return frozenset(f.name for f in fields(cls) if f.type == "float")


def _nan_to_null(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _nan_to_null(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nan_to_null(v) for v in value]
    return value


@dataclass
class Detection(BusMessage):
    """Where vision found the cellbot in one frame (pixel and stage coordinates)."""

    TOPIC: ClassVar[str] = "vision/detection"
    frame_seq: int = 0
    found: bool = False
    x_px: float = float("nan")
    y_px: float = float("nan")
    x_um: float = float("nan")
    y_um: float = float("nan")
    quality: float = 0.0  # 0..1, how sure the detector is
    lost_frames: int = 0  # consecutive frames without a detection


@dataclass
class VisionPick(BusMessage):
    """The operator's choice of which object is the cellbot: track the blob nearest this sensor pixel."""

    TOPIC: ClassVar[str] = "vision/pick"
    x_px: float = float("nan")
    y_px: float = float("nan")
    source: str = ""  # who asked (node and client address), for the log


@dataclass
class VisionSettingsUpdate(BusMessage):
    """New values for the running vision node's [vision] settings (cellbot.settings.VisionSettings);
    None keeps the value in effect. The node checks them by the rig file's rules and answers in
    VisionStatus."""

    TOPIC: ClassVar[str] = "vision/settings"
    threshold: int | None = None
    dark_contrast: float | None = None
    blur_px: int | None = None
    min_area_px: float | None = None
    max_area_px: float | None = None
    roi_px: int | None = None
    association_radius_px: float | None = None
    reacquire_after_frames: int | None = None
    acquire_downscale: int | None = None
    source: str = ""


@dataclass
class VisionStatus(BusMessage):
    """What the vision node applies now, and its answer to the last pick or settings request.

    Published after every answer and once a second, so a page that opens later sees it too.
    """

    TOPIC: ClassVar[str] = "vision/status"
    settings: dict = field(default_factory=dict)  # every [vision] setting in effect
    target: str = "best"  # "best" (acquisition's choice) or "picked" (the operator's, since `picked_px`)
    picked_px: list = field(default_factory=list)  # [x, y] where the operator's pick was found
    answered: int = 0  # requests answered so far (a new answer: this grew)
    request: str = ""  # the last answered request: "pick" | "settings"
    ok: bool = True
    text: str = ""  # what was done, or why it was refused
    source: str = ""  # who asked


@dataclass
class Obstacles(BusMessage):
    """The obstacle circles (other cells, debris) vision saw in one frame, stage frame: published at most
    every [obstacles] publish_period_s (host/vision/obstacles.py finds them; `cellbot goto --obstacles auto`
    and the dashboard read them). Entry i of x_um, y_um and radius_um is one circle, an obstacle file's row."""

    TOPIC: ClassVar[str] = "vision/obstacles"
    frame_seq: int = 0  # the frame they were seen in
    x_um: list = field(default_factory=list)  # centre x of each circle (um)
    y_um: list = field(default_factory=list)  # centre y of each circle (um)
    radius_um: list = field(default_factory=list)  # radius of each circle, a cell's halo included (um)
    region_px: list = field(default_factory=list)  # [x, y, width, height]: the sensor region searched


@dataclass
class RobotState(BusMessage):
    """Estimated stage position and filtered velocity of the cellbot."""

    TOPIC: ClassVar[str] = "state"
    x_um: float = float("nan")
    y_um: float = float("nan")
    vx_um_s: float = float("nan")
    vy_um_s: float = float("nan")
    valid: bool = False


@dataclass
class ReferencePoint(BusMessage):
    """The desired position now (the controller samples its horizon from the path)."""

    TOPIC: ClassVar[str] = "reference"
    x_um: float = 0.0
    y_um: float = 0.0


@dataclass
class FieldRequest(BusMessage):
    """What a node asks of the coils: the control core's FieldCommand (cellbot.control.command) with who
    asked and why. Field off is amplitude 0, as in the core and on the wire (the default message is a
    field-off request). The link's CommandGate decides what reaches the driver."""

    TOPIC: ClassVar[str] = "cmd/field"
    frequency_hz: float = 0.0
    heading_rad: float = 0.0
    amplitude: float = 0.0  # 0: field off
    source: str = ""  # publishing node, for the log
    reason: str = ""  # why (e.g. "safe: vision lost")

    @property
    def is_field_off(self) -> bool:
        return self.amplitude == 0.0


@dataclass
class OperatorStop(BusMessage):
    """An operator's STOP for the supervisor (e.g. the dashboard's button); stop = False releases it.

    The supervisor latches it as a safe-stop rule, so the field stays off until an operator
    releases it. Under cmd/ so that a replay never sends it to a live rig.
    """

    TOPIC: ClassVar[str] = "cmd/operator_stop"
    stop: bool = True
    source: str = ""  # who asked (node and client address), for the log
    reason: str = ""


@dataclass
class FirmwareStatus(BusMessage):
    """The driver's STATUS telemetry plus the link's own view of the connection."""

    TOPIC: ClassVar[str] = "fw/status"
    link: str = "disconnected"  # disconnected | handshake | connected
    state: str = "UNKNOWN"
    fault: str = "NONE"
    uptime_ms: int = 0
    frequency_hz: float = 0.0
    heading_rad: float = 0.0
    amplitude: float = 0.0
    last_seq: int = 0
    counters: dict = field(default_factory=dict)
    nacks: int = 0
    detail: str = ""


@dataclass
class NodeHeartbeat(BusMessage):
    """A node's loop is alive (the liveliness token only proves the session is)."""

    TOPIC: ClassVar[str] = "heartbeat"  # published under heartbeat/<node>
    node: str = ""
    loop_hz: float = 0.0
    detail: str = ""
    warning: str = ""  # a standing problem that does not stop the rig (the supervisor logs and reports it)
    deadline_misses: int = (
        0  # deadlines missed so far (a late heartbeat to the driver, a late control period)
    )
    priority: str = ""  # the OS priority the node was granted, in words; "" when none was asked


@dataclass
class SimClock(BusMessage):
    """The simulator's time, `t_ns`: what now is for every node on `[supervisor] clock = "simulated"`
    (cellbot.bus.clock). Sent again with the same time when an answer is overdue."""

    TOPIC: ClassVar[str] = "sim/clock"


@dataclass
class ClockAck(BusMessage):
    """A node on the simulated clock is done at `t_ns`: every thread of it waits, for input or for a
    later time. The simulator steps on once every such node is done and has heard what was published."""

    TOPIC: ClassVar[str] = "sim/ack"  # published under sim/ack/<node>
    node: str = ""
    next_ns: int = 0  # the earliest time one of its threads waits for
    heard: dict = field(default_factory=dict)  # topic it subscribes to -> newest t_ns received (-1: none)
    published: dict = field(default_factory=dict)  # topic -> newest t_ns it published


@dataclass
class SupervisorStatus(BusMessage):
    """Rig health as the supervisor sees it; `safe` means the field is held off."""

    TOPIC: ClassVar[str] = "supervisor/status"
    safe: bool = True
    reason: str = ""
    nodes: dict = field(default_factory=dict)  # node -> "alive" | "silent" | "dead"
    warnings: dict = field(default_factory=dict)  # node -> its standing warning (the rig runs on)
    priority: str = ""  # the OS priority the supervisor (the bus router) got, in words


@dataclass
class ModelUpdate(BusMessage):
    """A newly learned model for the running controller (`cellbot learn fit --rig RIG`): the file to
    load, which the controller and the publisher must both see (one machine or a shared folder)."""

    TOPIC: ClassVar[str] = "model"
    path: str = ""
    source: str = ""  # who published it, for the log


@dataclass
class JobStatus(BusMessage):
    """Progress of the experiment job the controller node runs (cellbot.workflow.jobs)."""

    TOPIC: ClassVar[str] = "controller/job"
    job_id: str = ""
    state: str = "idle"  # idle | waiting (for a safe-to-run rig) | running | done | failed
    kind: str = ""
    k: int = 0
    total: int = 0
    log_path: str = ""
    error: str = ""
    reference_x_um: float = float("nan")  # the running job's reference now (a track job's path), for plots
    reference_y_um: float = float("nan")
    online: bool = False  # the job learns the model while it runs (cellbot.learning.online)
    learned: int = 0  # samples online learning holds so far (rolled-back ones left out)
    model_error_um_s: float = float("nan")  # held-back mean error after the newest check (NaN: none yet)


@dataclass
class Frame:
    """A camera frame: 8-bit grayscale pixels of a region at (roi_x, roi_y)."""

    TOPIC: ClassVar[str] = "camera/frame"
    t_ns: int
    seq: int
    pixels: np.ndarray  # (height, width) uint8
    roi_x: int = 0
    roi_y: int = 0

    _HEADER: ClassVar[struct.Struct] = struct.Struct("<4sHqQIIII")  # magic, version, t_ns, seq, w, h, x, y
    _MAGIC: ClassVar[bytes] = b"CBFR"

    def encode(self, into: bytearray | None = None) -> bytearray:
        """Header and pixels in one buffer, the pixels copied once; into `into` when it has the
        right size (a publisher reuses its buffer: a fresh 5 MB one costs ~0.5 ms more to fault in).
        `header + pixels.tobytes()` copied twice: 1.5-7 ms for a 5 MB frame on a busy machine."""
        if self.pixels.ndim != 2 or self.pixels.dtype != np.uint8:
            raise BusMessageError(
                f"Frame: pixels are {self.pixels.dtype} of shape {self.pixels.shape}; a frame "
                "is 8-bit grayscale, a 2-D uint8 array (convert with cv2.cvtColor / astype)"
            )
        h, w = self.pixels.shape
        n = self._HEADER.size
        payload = into if into is not None and len(into) == n + w * h else bytearray(n + w * h)
        self._HEADER.pack_into(
            payload, 0, self._MAGIC, SCHEMA_VERSION, self.t_ns, self.seq, w, h, self.roi_x, self.roi_y
        )
        np.frombuffer(payload, dtype=np.uint8, offset=n).reshape(h, w)[:] = self.pixels
        return payload

    @classmethod
    def decode(cls, payload: bytes | bytearray) -> Frame:
        """The pixels are a view into `payload`, not a copy."""
        n = cls._HEADER.size
        if len(payload) < n:
            raise BusMessageError(f"Frame: {len(payload)} bytes, shorter than its header")
        magic, version, t_ns, seq, w, h, x, y = cls._HEADER.unpack_from(payload)
        if magic != cls._MAGIC or version != SCHEMA_VERSION:
            raise BusMessageError("Frame: not a cellbot frame of this schema version")
        if len(payload) != n + w * h:
            raise BusMessageError(f"Frame: {len(payload) - n} pixel bytes for {w} x {h}")
        pixels = np.frombuffer(payload, dtype=np.uint8, offset=n).reshape(h, w)
        return cls(t_ns, seq, pixels, x, y)


ALL_TYPES = (
    Frame,
    Detection,
    VisionPick,
    VisionSettingsUpdate,
    VisionStatus,
    Obstacles,
    RobotState,
    ReferencePoint,
    FieldRequest,
    OperatorStop,
    FirmwareStatus,
    NodeHeartbeat,
    SupervisorStatus,
    ModelUpdate,
    JobStatus,
)
