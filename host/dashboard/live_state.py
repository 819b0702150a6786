"""What the page shows, gathered from bus messages: pure (values in, a JSON-ready dict out).

Overlays are drawn in sensor pixels (the image the operator sees), so stage
positions (state, reference, path) are mapped back through the rig's pixel ->
stage calibration. The tracking error is |state - newest reference| at each state.
The STOP the operator asked for counts as confirmed only when the firmware's own
STATUS, received after the request, says the field is off. Online learning is shown
per job from its JobStatus: on or off, the samples learned, and the held-back model
error after each of the learner's checks (a new job starts a new history).
Obstacles are keep-out circles (x_um, y_um, radius_um) and polygons by source (the rig's
obstacle file, the operator's zones, or any other that gives such a list), drawn alike.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict

import numpy as np

from ..bus.messages import (
    Detection,
    FieldRequest,
    FirmwareStatus,
    JobStatus,
    NodeHeartbeat,
    ReferencePoint,
    RobotState,
    SupervisorStatus,
    VisionStatus,
)
from ..settings import DashboardSettings
from ..settings_file import default_of

FIELD_ON_STATES = ("ACTIVE",)


class StageToPixel:
    """The inverse of the rig's PixelToStage (a similarity transform with an optional mirror)."""

    def __init__(self, pixel_to_stage):
        self._inverse = np.linalg.inv(pixel_to_stage.matrix)
        self._origin_px = pixel_to_stage.origin_px
        self.px_per_um = float(np.sqrt(abs(np.linalg.det(self._inverse))))  # a similarity: one scale

    def transform(self, xy_um) -> np.ndarray:
        return np.asarray(xy_um, dtype=float) @ self._inverse.T + self._origin_px


class LiveState:
    def __init__(
        self,
        stage_to_pixel: StageToPixel,
        *,
        trail_points: int = default_of(DashboardSettings, "trail_points"),
    ):
        self.to_px = stage_to_pixel
        self.trail_px: deque = deque(maxlen=trail_points)
        self.reference_px: deque = deque(maxlen=trail_points)
        self.error_um: deque = deque(maxlen=trail_points)  # (t_s, error)
        self.path_px: list = []
        self.plan_px: list = []  # the planned path of the page's goto
        self.obstacles: dict[str, list[dict]] = {}  # source -> circles, drawn alike whatever the source
        self.obstacle_polygons: dict[str, list[list]] = {}  # source -> polygons' vertices (px)
        self.feasibility: dict | None = None  # the last path checked against the model (Schedule.to_dict)
        self.detection: Detection | None = None
        self.state: RobotState | None = None
        self.reference: ReferencePoint | None = None
        self.command: FieldRequest | None = None
        self.firmware: FirmwareStatus | None = None
        self.supervisor: SupervisorStatus | None = None
        self.job: JobStatus | None = None
        self.vision: VisionStatus | None = None  # the settings the vision node applies, its target
        self.heartbeats: dict[str, tuple[NodeHeartbeat, float]] = {}
        self.disturbance: dict | None = None
        self.image: dict = {}
        self.stop_request: dict | None = None
        self.model_error_um_s: deque = deque(maxlen=trail_points)  # (t_s, held-back error) of this job

    def feed(self, msg, now_s: float) -> None:
        if isinstance(msg, Detection):
            self.detection = msg
            if msg.found:
                self.trail_px.append((round(msg.x_px, 1), round(msg.y_px, 1)))
        elif isinstance(msg, RobotState):
            self.state = msg
            if msg.valid and self.reference is not None:
                error = math.hypot(msg.x_um - self.reference.x_um, msg.y_um - self.reference.y_um)
                self.error_um.append((round(now_s, 3), round(error, 2)))
        elif isinstance(msg, ReferencePoint):
            self.reference = msg
            self.reference_px.append(tuple(np.round(self.to_px.transform([msg.x_um, msg.y_um]), 1)))
        elif isinstance(msg, FieldRequest):
            self.command = msg
        elif isinstance(msg, FirmwareStatus):
            self.firmware = msg
            self._confirm_stop(msg, now_s)
        elif isinstance(msg, SupervisorStatus):
            self.supervisor = msg
        elif isinstance(msg, JobStatus):
            self._learning(msg, now_s)
            self.job = msg
        elif isinstance(msg, VisionStatus):
            self.vision = msg
        elif isinstance(msg, NodeHeartbeat):
            self.heartbeats[msg.node] = (msg, now_s)

    def stop_requested(self, now_s: float, by: str) -> None:
        self.stop_request = {"at_s": now_s, "by": by, "confirmed": False, "latency_ms": None, "state": ""}

    def set_path_um(self, points_um) -> None:
        """The desired path being played (empty: none)."""
        self.path_px = self._polyline_px(points_um)

    def set_plan_um(self, points_um) -> None:
        """The path a goto planned (empty: none)."""
        self.plan_px = self._polyline_px(points_um)

    def set_obstacles(self, source: str, circles_um, polygons_um=()) -> None:
        """Keep-out circles (x_um, y_um, radius_um) and convex polygons (vertices in um) from one source
        (the rig's obstacle file, the operator's zones, vision), replacing that source's earlier ones."""
        self.obstacles[source] = [
            {
                "x_um": float(x),
                "y_um": float(y),
                "radius_um": float(r),
                **dict(zip(("x_px", "y_px"), np.round(self.to_px.transform([x, y]), 1).tolist())),
                "radius_px": round(float(r) * self.to_px.px_per_um, 1),
            }
            for x, y, r in circles_um
        ]
        self.obstacle_polygons[source] = [self._polyline_px(vertices) for vertices in polygons_um]

    def _polyline_px(self, points_um) -> list:
        points = np.asarray(points_um, dtype=float).reshape(-1, 2)
        if len(points) > 400:  # the page needs a polyline, not every sample
            points = points[np.linspace(0, len(points) - 1, 400).round().astype(int)]
        return np.round(self.to_px.transform(points), 1).tolist() if len(points) else []

    def snapshot(self, now_s: float) -> dict:
        """The page's whole state, JSON-ready."""
        return {
            "type": "state",
            "t_s": round(now_s, 3),
            "image": self.image,
            "detection": _plain(self.detection),
            "state": _plain(self.state),
            "trail_px": list(self.trail_px),
            "reference_px": list(self.reference_px),
            "path_px": self.path_px,
            "plan_px": self.plan_px,
            "obstacles": self.obstacles,
            "obstacle_polygons": self.obstacle_polygons,
            "feasibility": self.feasibility,
            "error_um": list(self.error_um),
            "command": _plain(self.command),
            "disturbance": self.disturbance,
            "firmware": _plain(self.firmware),
            "supervisor": _plain(self.supervisor),
            "job": _plain(self.job),
            "vision": _plain(self.vision),
            "nodes": self._nodes(now_s),
            "stop": self.stop_request,
            "learning": self._learning_snapshot(),
        }

    def _learning(self, job: JobStatus, now_s: float) -> None:
        """A new held-back error of the running job's online learning joins its history."""
        if self.job is None or job.job_id != self.job.job_id:
            self.model_error_um_s.clear()
        error = job.model_error_um_s
        if job.online and math.isfinite(error):
            if not self.model_error_um_s or self.model_error_um_s[-1][1] != round(error, 4):
                self.model_error_um_s.append((round(now_s, 3), round(error, 4)))

    def _learning_snapshot(self) -> dict:
        job = self.job
        if job is None:
            return {"online": False, "job_id": None, "learned": 0, "model_error_um_s": []}
        return {
            "online": job.online,
            "job_id": job.job_id,
            "state": job.state,
            "learned": job.learned,
            "model_error_um_s": list(self.model_error_um_s),
        }

    def _confirm_stop(self, fw: FirmwareStatus, now_s: float) -> None:
        req = self.stop_request
        if req is None or req["confirmed"]:
            return
        if fw.link == "connected" and fw.state not in FIELD_ON_STATES and now_s >= req["at_s"]:
            req.update(confirmed=True, latency_ms=round(1000 * (now_s - req["at_s"])), state=fw.state)

    def _nodes(self, now_s: float) -> dict:
        verdicts = self.supervisor.nodes if self.supervisor else {}
        nodes = {}
        for name in sorted(set(verdicts) | set(self.heartbeats)):
            beat, seen_s = self.heartbeats.get(name, (None, None))
            nodes[name] = {
                "state": verdicts.get(name, "not supervised"),
                "loop_hz": round(beat.loop_hz, 1) if beat else None,
                "detail": beat.detail if beat else "",
                "heartbeat_age_s": round(now_s - seen_s, 2) if seen_s is not None else None,
                "priority": beat.priority if beat else "",
                "deadline_misses": beat.deadline_misses if beat else None,
            }
        return nodes


def _plain(msg) -> dict | None:
    """A message as a JSON-ready dict (NaN -> None: JSON has no NaN)."""
    if msg is None:
        return None
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(msg).items()}
