"""The dashboard node: serves the page and bridges the bus and the browsers (both ways).

Bus -> page: every topic the operator watches feeds LiveState; at `stream_fps`
the newest frame is encoded (overview, zoom on the cellbot, mask preview of the
detector settings being tuned) and sent with the state. Page -> bus: STOP and
release go to the supervisor as OperatorStop (never straight to the link: the
supervisor owns the safe stop, and its SupervisorStatus would undo a direct
one); a click on the image picks which object the vision node tracks
(VisionPick), and tuned detector settings, once previewed here, are applied by
the vision node (VisionSettingsUpdate): it checks them and answers on
vision/status, and its answer, not this node's guess, is what every page shows;
a chosen or drawn path is played as ReferencePoint messages every control
period for the controller node to track; workflow steps (circular training,
tracking a path with the chosen MPC mode, learning online or not, abort) are jobs for the controller
node (cellbot.workflow.bus_session), asked from a worker thread so the node's
loop never waits on a reply. Iterate is a tracking job like any other, followed
by its JobStatus; when it is done the model is refitted on its run log in a
child process (iteration.py) and the new model is the one the page's next
Track and Iterate use. The session video is written here.

A chosen or drawn path is judged here by `cellbot track`'s own feasibility check
(workflow.jobs.path_schedule). Obstacles are drawn by source (the rig's obstacle file,
the operator's keep-out zones; any list of circles fits, LiveState.set_obstacles). A
goto click is planned here with the planner the job uses (so a goal in a zone is refused
before anything moves) and sent as the JobSpec `cellbot goto` builds, the zones as its
`keep_out`; when it ends the cellbot is held where it is, and a failed one also stops the
field (OperatorStop) and says why. The check and the plan take tenths of a second, so they
run on the asking thread and come back through the inbox (PathJudged, GotoPlanned): a STOP
never waits behind them, and a goto clicked before a STOP is dropped, not sent after it.
"""

from __future__ import annotations

import logging
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from ..bus.messages import (
    Detection,
    FieldRequest,
    FirmwareStatus,
    Frame,
    JobStatus,
    ModelUpdate,
    NodeHeartbeat,
    OperatorStop,
    ReferencePoint,
    RobotState,
    SupervisorStatus,
    VisionPick,
    VisionSettingsUpdate,
    VisionStatus,
)
from ..bus.zenoh_bus import Inbox
from ..control.obstacle_files import keep_out_circles, load_obstacles
from ..control.planner import plan_path
from ..control.references import ArcLengthPath, line
from ..errors import CellbotError
from ..nodes.base import HEARTBEAT_PERIOD_S, Node
from ..settings import MPC_MODES as SETTING_MPC_MODES
from ..settings import DetectorSettings
from ..vision.blobs import DarkBlobDetector
from ..vision.calibration import PixelToStage
from ..workflow.bus_session import ABORT_SERVICE, JOB_SERVICE, JobReply
from ..workflow.jobs import JobSpec, PathSpec, goal_of, goto_workspace, path_schedule
from .access import AccessPolicy, dashboard_names
from .frame_stream import KIND_FULL, KIND_MASK, KIND_ZOOM, FrameEncoder, Window, candidates, mask_preview
from .iteration import Refit, Refitter
from .live_state import LiveState, StageToPixel
from .path_player import SHAPES, PathPlayer, shape_path
from .server import DashboardServer
from .session_video import SessionVideo

log = logging.getLogger("cellbot.dashboard")

WATCHED = (
    Detection,
    RobotState,
    ReferencePoint,
    FieldRequest,
    FirmwareStatus,
    SupervisorStatus,
    JobStatus,
    VisionStatus,
    ModelUpdate,
)
# the page lists the GP modes first; "none" is the naive MPC on the linear calibration
MPC_MODES = tuple(m for m in SETTING_MPC_MODES if m != "none") + ("none",)
JOB_REPLY_TIMEOUT_S = 5.0
DETECTOR_FIELDS = tuple(f.name for f in fields(DetectorSettings))  # what the page tunes: [vision]'s detector
VISION_SILENT_S = 2.0  # no vision heartbeat for this long: no vision node to ask
ANSWERED_OPS = {"pick": "select", "settings": "detector_apply"}  # vision's answer -> the page's request
MAX_KEEP_OUT = 50  # operator keep-out zones at once
GOTO_SPEED_UM_S = 10.0  # `cellbot goto`'s default speed
REQUEST_ERRORS = (CellbotError, ValueError, TypeError, KeyError, OSError)  # a page's bad request: one notice


@dataclass(frozen=True)
class GotoRefused:
    """The controller refused the page's goto job (from the asking thread, through the inbox)."""

    log_path: str


@dataclass(frozen=True)
class GotoPlanned:
    """The page's goto has its plan (from the asking thread, through the inbox); the node's loop asks the
    controller for it unless a STOP came after the click (`stops` is the STOP count at the click)."""

    spec: JobSpec
    plan_um: np.ndarray
    zones: int
    stops: int


@dataclass(frozen=True)
class PathJudged:
    """A path's feasibility (Schedule.to_dict), worked out on the asking thread, for every page."""

    shown: dict


class DashboardNode(Node):
    NAME = "dashboard"

    def __init__(self, rig, bus, *, clock=time.monotonic):
        super().__init__(rig, bus)
        self.clock = clock
        cfg = rig.dashboard
        self.calibration = PixelToStage.from_settings(rig.calibration)
        self.live = LiveState(StageToPixel(self.calibration), trail_points=cfg.trail_points)
        self.encoder = FrameEncoder(
            width_px=cfg.stream_width_px, jpeg_quality=cfg.jpeg_quality, zoom_px=cfg.zoom_px
        )
        self.detector_settings = {name: getattr(rig.vision, name) for name in DETECTOR_FIELDS}
        self.detector = DarkBlobDetector(**self.detector_settings)
        self.roi_px = rig.vision.roi_px  # candidates are found as acquisition finds them
        self.video = SessionVideo(cfg.directory, fps=rig.camera.fps, crop_px=cfg.zoom_px)
        self.player = PathPlayer()
        self.model_path = rig.control.model  # the model tracking jobs use: the rig's, then each iteration's
        self.model, self.model_problem = _load_model(self.model_path)
        self.refitter = Refitter()
        self._iterations: dict[str, Refit] = {}  # run log path of an iteration's tracking job -> its refit
        self.directory = Path(cfg.directory).absolute()  # one path for this and the controller node
        self.obstacles_file = str(Path(cfg.obstacles).absolute()) if cfg.obstacles else ""
        self.obstacles_problem = self._load_obstacle_file()
        self.keep_out: list[tuple[float, float, float]] = []  # the operator's zones, stage frame (um)
        self._gotos: set[str] = set()  # run logs of the goto jobs this page started and still follows
        # the controller's replies, feasibility checks and goto plans: never in the node's loop, where a
        # STOP queued behind one would wait for it
        self._asking = ThreadPoolExecutor(max_workers=1, thread_name_prefix="dashboard-asking")
        self._stops = 0  # STOPs pressed: a goto clicked before the newest one is never sent
        self._frame: Frame | None = None
        self._vision_answered: int | None = None  # the vision node's answer count last seen
        self._stream_period_s = 1.0 / cfg.stream_fps
        self._next_stream_s = self._next_reference_s = clock()

    def setup(self) -> None:
        self.inbox = Inbox(4096)
        for msg_type in WATCHED:
            self.bus.subscribe(msg_type, callback=self.inbox.put)
        self.bus.subscribe(NodeHeartbeat, suffix="*", callback=self.inbox.put)
        self.frames = self.bus.subscribe(Frame, depth=8)  # every frame for the video, the newest for the page
        self.operator = self.bus.publisher(OperatorStop)
        self.references = self.bus.publisher(ReferencePoint)
        self.picks = self.bus.publisher(VisionPick)
        self.vision_updates = self.bus.publisher(VisionSettingsUpdate)
        cfg = self.rig.dashboard
        policy = AccessPolicy(cfg.token, dashboard_names(cfg.bind, cfg.allowed_hosts))
        self.server = DashboardServer(
            policy=policy, hello=self._hello(), host=cfg.bind, port=cfg.port, on_request=self._queue_request
        )
        self.server.start()
        self.detail = f"serving {self.server.url}"
        log.info("dashboard on %s", self.server.url)
        print(f"dashboard: {self.server.url}", flush=True)

    def _queue_request(self, req: dict, peer: str) -> None:
        """From the server's thread: handled in the node's loop, in order with the bus messages."""
        self.inbox.put((req, peer))

    def step(self) -> None:
        now = self.clock()
        wake_s = min(self._next_stream_s, self._next_reference_s if self.player.path else math.inf)
        first = self.inbox.get(min(max(0.0, wake_s - now), HEARTBEAT_PERIOD_S))
        now = self.clock()
        for item in ([first] if first is not None else []) + self.inbox.drain():
            self._take(item, now)
        for frame in self.frames.drain():
            self._frame = frame
            self.video.write(frame.pixels, self._center_in(frame))
        if self.player.path is not None and now >= self._next_reference_s:
            self._play(now)
        if now >= self._next_stream_s:
            self._next_stream_s = max(self._next_stream_s + self._stream_period_s, now)
            self._stream(now)

    def _take(self, item, now: float) -> None:
        """One inbox item: a page's request, a bus message, or an answer from the asking thread."""
        if isinstance(item, tuple):
            req, peer = item
            self._request(req, peer, now)
            return
        if isinstance(item, VisionStatus):
            self._vision_answer(item)
        elif isinstance(item, JobStatus):
            self._follow_iteration(item)
            self._follow_goto(item)
        elif isinstance(item, GotoPlanned):
            self._send_goto(item)
            return
        elif isinstance(item, GotoRefused):
            self._gotos.discard(item.log_path)
            self.live.set_plan_um([])
            return
        elif isinstance(item, PathJudged):
            self.live.feasibility = item.shown
            return
        elif isinstance(item, Refit):
            self._refitted(item)
            return
        elif isinstance(item, ModelUpdate):  # `learn fit --rig`: Track and Iterate use it from now on
            self.model_path = item.path
            self.model, self.model_problem = _load_model(self.model_path)
            return
        self.live.feed(item, now)

    def teardown(self) -> None:
        self.video.stop()
        self._asking.shutdown(wait=True, cancel_futures=True)
        self.refitter.close()
        if hasattr(self, "server"):
            self.server.stop()

    # ---- page -> bus -------------------------------------------------------------------------

    def _request(self, req: dict, peer: str, now: float) -> None:
        op = req.get("op")
        handler = getattr(self, f"_op_{op}", None) if isinstance(op, str) and op.isidentifier() else None
        try:
            if handler is None:
                raise ValueError(f"unknown request {op!r}")
            text = handler(req, peer, now)
            ok = True
        except REQUEST_ERRORS as exc:
            text, ok = str(exc), False
        if text is not None:  # None: the asking thread answers when its work is done
            self.server.notice({"type": "notice", "op": op, "ok": ok, "text": text, "peer": peer})

    def _off_loop(self, op: str, peer: str, work, *args) -> None:
        """A page's request finished on the asking thread: its answer (work's text, or what went wrong)
        to every page, as the node's loop answers the others."""

        def run() -> None:
            try:
                text, ok = work(*args), True
            except REQUEST_ERRORS as exc:
                text, ok = str(exc), False
            if text is not None:
                self.server.notice({"type": "notice", "op": op, "ok": ok, "text": text, "peer": peer})

        self._asking.submit(run)

    def _op_stop(self, req, peer, now) -> str:
        self._stops += 1
        self.operator.put(OperatorStop(stop=True, source=f"dashboard ({peer})", reason="STOP button"))
        self.live.stop_requested(now, peer)
        self.player.stop()
        self.live.set_path_um([])
        log.warning("operator STOP from %s", peer)
        return "STOP sent to the supervisor; waiting for the firmware to report the field off"

    def _op_release(self, req, peer, now) -> str:
        self.operator.put(OperatorStop(stop=False, source=f"dashboard ({peer})", reason="released"))
        log.warning("operator STOP released from %s", peer)
        return "STOP released; the supervisor lets the field on when every other rule holds"

    def _op_path(self, req, peer, now) -> str:
        speed_um_s = float(req.get("speed_um_s", 15.0))
        if req.get("points_px"):
            points_um = self.calibration.transform(_points_px(req["points_px"]))
            path, name = ArcLengthPath(points_um, speed_um_s), "drawn"
        else:
            state = self.live.state
            if state is None or not state.valid:
                raise ValueError("no valid robot state yet: a shape starts where the cellbot is")
            name = str(req.get("shape", "lemniscate"))
            path = shape_path(name, float(req.get("size_um", 40.0)), speed_um_s, (state.x_um, state.y_um))
        self.player.start(path, now, name)
        self.live.set_path_um(path.points_um)
        self._next_reference_s = now
        return f"tracking the {name} path ({path.length_um:.0f} um at {speed_um_s:g} um/s)"

    def _op_feasibility(self, req, peer, now) -> None:
        """The chosen or drawn path at its speed against the model's top speeds: `cellbot track`'s check
        (workflow.jobs.path_schedule), worked out on the asking thread and shown on every page."""
        if self.model is None:
            raise ValueError(f"no model to judge the path by ({self.model_problem})")
        speed_um_s = float(req.get("speed_um_s", 15.0))
        if not (math.isfinite(speed_um_s) and speed_um_s > 0):
            raise ValueError(f"speed_um_s = {speed_um_s!r}; give a positive speed in um/s")
        if req.get("points_px"):
            points_um, name = self.calibration.transform(_points_px(req["points_px"])), "drawn"
        else:
            name = str(req.get("shape", "lemniscate"))
            points_um = shape_path(name, float(req.get("size_um", 40.0)), speed_um_s, (0.0, 0.0)).points_um
        self._off_loop("feasibility", peer, self._judge, name, points_um, speed_um_s, self.model)

    def _judge(self, name: str, points_um: np.ndarray, speed_um_s: float, model) -> str:
        """On the asking thread: the check, for every page (through the inbox), in one line."""
        schedule = path_schedule(points_um, speed_um_s, model, self.rig.control.f_max_hz)
        self.inbox.put(PathJudged({"path": name, **schedule.to_dict()}))
        auto = f"auto speed {schedule.auto_speed_um_s:.1f} um/s at margin {schedule.margin:g}"
        if schedule.problem is None:
            return f"the {name} path is feasible at {speed_um_s:g} um/s ({auto})"
        return f"the {name} path is infeasible at {speed_um_s:g} um/s: {schedule.problem.message()}; {auto}"

    def _op_keep_out_add(self, req, peer, now) -> str:
        """A keep-out circle at a sensor pixel, its radius in px (dragged) or um; every goto from the page
        avoids it."""
        if len(self.keep_out) >= MAX_KEEP_OUT:
            raise ValueError(f"{MAX_KEEP_OUT} keep-out zones already: remove one first")
        x_um, y_um = self.calibration.transform([float(req["x_px"]), float(req["y_px"])])
        radius_um = (
            float(req["radius_um"])
            if "radius_um" in req
            else float(req["radius_px"]) / self.live.to_px.px_per_um
        )
        (circle,) = keep_out_circles([(x_um, y_um, radius_um)], "keep-out zone")
        self.keep_out.append((*circle.center_um, circle.radius_um))
        self.live.set_obstacles("keep-out", self.keep_out)
        return f"keep-out zone {len(self.keep_out)} at ({x_um:.0f}, {y_um:.0f}) um, radius {radius_um:.1f} um"

    def _op_keep_out_remove(self, req, peer, now) -> str:
        """Remove one keep-out zone (its 1-based number), or all of them (`all`)."""
        if req.get("all"):
            removed, self.keep_out = len(self.keep_out), []
            self.live.set_obstacles("keep-out", self.keep_out)
            return f"removed {removed} keep-out zone(s)"
        number = int(req["number"])
        if not 1 <= number <= len(self.keep_out):
            raise ValueError(f"no keep-out zone {number}: there are {len(self.keep_out)}")
        del self.keep_out[number - 1]
        self.live.set_obstacles("keep-out", self.keep_out)
        return f"removed keep-out zone {number}; {len(self.keep_out)} left"

    def _op_goto(self, req, peer, now) -> None:
        """A goto job to the clicked pixel around the rig's obstacles and the operator's zones, as
        `cellbot goto` runs it (a JobSpec for the controller node); the plan is made on the asking thread
        (a goal in a zone is refused before anything moves) and drawn here."""
        if not self.model_path:
            raise ValueError("goto needs a learned model: set [control] model in the rig file")
        if self.obstacles_problem:
            raise ValueError(f"the rig's obstacle file cannot be used: {self.obstacles_problem}")
        state = self.live.state
        if state is None or not state.valid:
            raise ValueError("no valid robot state yet: a goto starts where the cellbot is")
        goal = self.calibration.transform([float(req["x_px"]), float(req["y_px"])])
        if not np.all(np.isfinite(goal)):
            raise ValueError("x_px and y_px are the clicked sensor pixel (finite numbers)")
        stamp = time.strftime("%Y%m%d-%H%M%S")
        spec = JobSpec(
            "goto",
            str(self.directory / f"{stamp}-goto.run.npz"),
            model_path=self.model_path,
            mode=self.rig.control.mode,
            path=PathSpec(speed_um_s=float(req.get("speed_um_s", GOTO_SPEED_UM_S))),
            name=f"{stamp}-goto",
            goal_um=(float(goal[0]), float(goal[1])),
            obstacles_file=self.obstacles_file,
            keep_out=tuple(self.keep_out),
        )
        workspace = goto_workspace(spec, self.rig)
        self.directory.mkdir(parents=True, exist_ok=True)  # OSError: a one-line refusal, here
        self._off_loop("goto", peer, self._plan, spec, (state.x_um, state.y_um), workspace, self._stops)

    def _plan(self, spec: JobSpec, start_um, workspace, stops: int) -> None:
        """On the asking thread: the goto's plan back to the node's loop (PlanningError: nothing sent)."""
        plan = plan_path(start_um, goal_of(spec), workspace)
        self.inbox.put(GotoPlanned(spec, plan, len(workspace.circles) + len(workspace.polygons), stops))

    def _send_goto(self, planned: GotoPlanned) -> None:
        """A planned goto to the controller, drawn; dropped if STOP was pressed since the click."""
        spec, plan, goal = planned.spec, planned.plan_um, goal_of(planned.spec)
        if planned.stops != self._stops:
            self.server.notice(
                {
                    "type": "notice",
                    "op": "goto",
                    "ok": False,
                    "text": "goto dropped: STOP pressed while planning",
                }
            )
            return
        self.player.stop()  # the job commands now; no played path competes with it afterwards
        self.live.set_path_um([])
        self.live.set_plan_um(plan)
        self._gotos.add(spec.log_path)
        self._asking.submit(self._ask, "goto", JOB_SERVICE, spec.to_json().encode(), spec.log_path)
        self.server.notice(
            {
                "type": "notice",
                "op": "goto",
                "ok": True,
                "text": f"goto ({goal[0]:.0f}, {goal[1]:.0f}) um: planned {_length_um(plan):.0f} um around "
                f"{planned.zones} zone(s) at {spec.path.speed_um_s:g} um/s; asking the controller "
                f"(run log {spec.log_path})",
            }
        )

    def _follow_goto(self, status: JobStatus) -> None:
        """The page's goto ended: the closed loop then holds the cellbot where it is (never a stale
        reference); a failed one also turns the field off (operator STOP) and says why in one line."""
        if status.log_path not in self._gotos or status.state not in ("done", "failed"):
            return
        self._gotos.discard(status.log_path)
        state = self.live.state
        if state is not None and state.valid:
            self.references.put(ReferencePoint(x_um=state.x_um, y_um=state.y_um))
        if status.state == "done":
            self.server.notice({"type": "notice", "op": "goto", "ok": True, "text": "goto done: at the goal"})
            return
        self.operator.put(OperatorStop(stop=True, source="dashboard", reason=f"goto failed: {status.error}"))
        self.live.set_plan_um([])
        self.server.notice(
            {
                "type": "notice",
                "op": "goto",
                "ok": False,
                "text": f"goto failed: {status.error}; field off (STOP): Release when ready",
            }
        )

    def _op_path_stop(self, req, peer, now) -> str:
        self.player.stop()
        self.live.set_path_um([])
        state = self.live.state
        if state is not None and state.valid:
            self.references.put(ReferencePoint(x_um=state.x_um, y_um=state.y_um))
            return "path stopped; holding the cellbot where it is"
        return "path stopped"

    def _op_detector(self, req, peer, now) -> str:
        settings = {**self.detector_settings, **{k: req[k] for k in DETECTOR_FIELDS if k in req}}
        settings["threshold"], settings["blur_px"] = int(settings["threshold"]), int(settings["blur_px"])
        self.detector = DarkBlobDetector(**settings)  # ValueError says what is wrong
        self.detector_settings = settings
        return "previewing; Apply sends these settings to the vision node"

    def _op_detector_apply(self, req, peer, now) -> str:
        """The settings to the vision node, which checks them by the rig file's rules and answers."""
        self._vision_listening(now)
        values = {k: req[k] for k in DETECTOR_FIELDS if req.get(k) is not None}
        if not values:
            raise ValueError(f"give at least one of {', '.join(DETECTOR_FIELDS)}")
        self.vision_updates.put(VisionSettingsUpdate(**values, source=f"dashboard ({peer})"))
        self._vision_answered = self._vision_answered or 0
        return "sent to the vision node: " + ", ".join(f"{k} = {v}" for k, v in values.items())

    def _op_select(self, req, peer, now) -> str:
        """The object nearest this sensor pixel is the cellbot: the vision node tracks it from now on."""
        self._vision_listening(now)
        x_px, y_px = float(req["x_px"]), float(req["y_px"])
        if not (math.isfinite(x_px) and math.isfinite(y_px)):
            raise ValueError("x_px and y_px are the clicked sensor pixel (finite numbers)")
        self.picks.put(VisionPick(x_px=x_px, y_px=y_px, source=f"dashboard ({peer})"))
        self._vision_answered = self._vision_answered or 0
        return f"asked the vision node to track the object at ({x_px:.0f}, {y_px:.0f}) px"

    def _vision_listening(self, now: float) -> None:
        beat = self.live.heartbeats.get("vision") or self.live.heartbeats.get("camera")  # inline vision
        if beat is None or now - beat[1] > VISION_SILENT_S:
            raise ValueError("no vision node answers (no heartbeat from it): is the rig running with vision?")

    def _vision_answer(self, status: VisionStatus) -> None:
        """A new answer of the vision node (its count grew) goes to every page as a notice."""
        seen, self._vision_answered = self._vision_answered, status.answered
        if seen is not None and status.answered > seen and status.request:
            self.server.notice(
                {
                    "type": "notice",
                    "op": ANSWERED_OPS.get(status.request, status.request),
                    "ok": status.ok,
                    "text": f"vision node: {status.text}",
                }
            )

    def _op_record(self, req, peer, now) -> str:
        if not req.get("on"):
            files = self.video.stop()
            return f"video stopped: {', '.join(map(str, files))}" if files else "not recording"
        if self._frame is None:
            raise ValueError("no camera frame yet: nothing to record")
        files = self.video.start(self._frame.pixels.shape)
        return f"recording {', '.join(map(str, files))}"

    def _op_workflow(self, req, peer, now) -> str:
        step = req.get("step")
        stamp = time.strftime("%Y%m%d-%H%M%S")
        if step == "circular":
            spec = JobSpec(
                "circular", str(self.directory / f"{stamp}-circular.run.npz"), name=f"{stamp}-circular"
            )
        elif step in ("track", "iterate"):
            if step == "iterate" and (self._iterations or self.refitter.busy):
                raise ValueError("an iteration is already running: wait for its refit")
            spec = self._track_spec(req, f"{stamp}-{step}")
            if step == "iterate":
                out = str(self.directory / f"{stamp}-iterate-model.npz")
                self._iterations[spec.log_path] = Refit(spec.model_path, spec.log_path, out)
        elif step == "abort":
            job = self.live.job
            if job is None or job.state not in ("waiting", "running"):
                raise ValueError("no workflow job is running")
            self._asking.submit(self._ask, "abort", ABORT_SERVICE, job.job_id.encode())
            return f"asking the controller to abort job {job.job_id}"
        elif step == "drive_to_start":
            return self._drive_to(req, now)
        else:
            raise ValueError(f"unknown workflow step {step!r}")
        self.directory.mkdir(parents=True, exist_ok=True)
        self._asking.submit(self._ask, "workflow", JOB_SERVICE, spec.to_json().encode())
        return f"asking the controller to run {spec.kind} (run log {spec.log_path})"

    def _track_spec(self, req, name: str) -> JobSpec:
        model = str(req.get("model") or self.model_path)
        if not model:
            raise ValueError(
                "tracking needs a learned model: set [control] model in the rig file "
                "(circular training, then `cellbot fit`)"
            )
        mode = str(req.get("mode", self.rig.control.mode))
        if mode not in MPC_MODES:
            raise ValueError(f"controller {mode!r} is not one of {', '.join(MPC_MODES)}")
        path = PathSpec(
            str(req.get("shape", "lemniscate")),
            float(req.get("size_um", 40.0)),
            float(req.get("speed_um_s", 15.0)),
            req.get("laps", 1),  # an integer >= 1, else PathSpec's one-line ValueError
        )
        shape_path(path.name, path.size_um, path.speed_um_s, (0.0, 0.0))  # ValueError names a bad shape
        online = req.get("online", self.rig.control.online)
        if not isinstance(online, bool):
            raise ValueError(f"online = {online!r}: true (learn the model during the run) or false")
        if online and mode == "none":
            raise ValueError(
                "online learning needs the GP: the naive MPC (none) has none; untick learn online"
            )
        return JobSpec(
            "track",
            str(self.directory / f"{name}-{mode}.run.npz"),
            model_path=model,
            mode=mode,
            online=online,
            path=path,
            name=f"{name}-{mode}",
        )

    def _follow_iteration(self, status: JobStatus) -> None:
        """An iteration's tracking job ended: refit on its run log (done), or give up (failed)."""
        job = self._iterations.get(status.log_path)
        if job is None or status.state not in ("done", "failed"):
            return
        del self._iterations[status.log_path]
        if status.state == "failed":
            self.server.notice(
                {
                    "type": "notice",
                    "op": "iterate",
                    "ok": False,
                    "text": f"the tracking run failed ({status.error}); no refit",
                }
            )
            return
        self.refitter.start(job, self.inbox.put)  # the result comes back through the inbox
        self.server.notice(
            {
                "type": "notice",
                "op": "iterate",
                "ok": True,
                "text": f"tracking run done ({status.log_path}); refitting the model",
            }
        )

    def _refitted(self, result: Refit) -> None:
        if result.error:
            self.server.notice(
                {
                    "type": "notice",
                    "op": "iterate",
                    "ok": False,
                    "text": f"refit failed: {result.error}; the model stays {self.model_path}",
                }
            )
            return
        self.model_path = result.out_path
        self.model, self.model_problem = _load_model(self.model_path)
        self.server.notice(
            {
                "type": "notice",
                "op": "iterate",
                "ok": True,
                "model": result.out_path,
                "text": f"refitted model ({result.added} new samples): {result.out_path}; Track and "
                "Iterate use it from now on (to keep it, set [control] model in the rig "
                "file)",
            }
        )

    def _drive_to(self, req, now) -> str:
        """A straight line from the cellbot to the picked start point, played like any path."""
        state = self.live.state
        if state is None or not state.valid:
            raise ValueError("no valid robot state yet: nothing to drive")
        target_um = self.calibration.transform([float(req["x_px"]), float(req["y_px"])])
        path = line((state.x_um, state.y_um), target_um, float(req.get("speed_um_s", 15.0)))
        self.player.start(path, now, "drive to start")
        self.live.set_path_um(path.points_um)
        self._next_reference_s = now
        return f"driving {path.length_um:.0f} um to the start point (the controller must run closed loop)"

    def _ask(self, op: str, service: str, payload: bytes, goto_log: str = "") -> None:
        """A request to the controller node, on the worker thread; its answer goes to every page (a
        refused goto back to the node's loop too)."""
        reply = self.bus.request(service, payload, timeout_s=JOB_REPLY_TIMEOUT_S)
        if reply is None:
            notice = {"ok": False, "text": f"no controller node answers on svc/{service}"}
        elif op == "abort":
            answer = JobReply.decode(reply)
            notice = {"ok": answer.accepted, "text": "abort requested" if answer.accepted else answer.error}
        else:
            answer = JobReply.decode(reply)
            notice = {
                "ok": answer.accepted,
                "text": f"job {answer.job_id} accepted"
                if answer.accepted
                else f"the controller refused the job: {answer.error}",
            }
        if goto_log and not notice["ok"]:
            self.inbox.put(GotoRefused(goto_log))
        self.server.notice({"type": "notice", "op": op, **notice})

    def _play(self, now: float) -> None:
        self._next_reference_s = max(self._next_reference_s + self.rig.control.dt_s, now)
        point = self.player.reference(now)
        if point is None:
            self.live.set_path_um([])
            self.server.notice({"type": "notice", "op": "path", "ok": True, "text": "path finished"})
            return
        self.references.put(ReferencePoint(x_um=float(point[0]), y_um=float(point[1])))

    # ---- bus -> page -------------------------------------------------------------------------

    def _stream(self, now: float) -> None:
        self._update_disturbance()
        snapshot = self.live.snapshot(now)
        snapshot["path"] = self.player.progress(now)
        snapshot["recording"] = {
            "on": self.video.recording,
            "files": [str(f) for f in self.video.files],
            "frames": self.video.frames,
        }
        snapshot["detector"] = self.detector_settings
        snapshot["model"] = self.model_path or None
        snapshot["iterating"] = bool(self._iterations) or self.refitter.busy
        snapshot["obstacles_file"] = {"path": self.obstacles_file or None, "problem": self.obstacles_problem}
        images = {}
        frame = self._frame
        if frame is not None:
            center = self._center_in(frame)
            full, zoom, meta = self.encoder.encode(frame.pixels, center)
            meta.update(seq=frame.seq, roi_x=frame.roi_x, roi_y=frame.roi_y)
            window = Window(**meta["zoom"])
            preview, blobs = mask_preview(frame.pixels, window, self.detector)
            snapshot["image"] = meta
            snapshot["mask_blobs"] = [
                {
                    "x_px": round(b.x_px + window.x0 + frame.roi_x, 1),
                    "y_px": round(b.y_px + window.y0 + frame.roi_y, 1),
                    "area_px": b.area_px,
                }
                for b in blobs
            ]
            snapshot["candidates"] = [
                {**c, "x_px": c["x_px"] + frame.roi_x, "y_px": c["y_px"] + frame.roi_y}
                for c in candidates(frame.pixels, self.detector, local_mean_px=self.roi_px)
            ]
            images = {KIND_FULL: full, KIND_ZOOM: zoom, KIND_MASK: self.encoder.jpeg(preview)}
        self.server.publish(snapshot, images)

    def _center_in(self, frame: Frame):
        """The cellbot's position in this frame's pixels (None when vision has not found it)."""
        det = self.live.detection
        if det is None or not det.found:
            return None
        return det.x_px - frame.roi_x, det.y_px - frame.roi_y

    def _update_disturbance(self) -> None:
        """The learned model's disturbance (mean, std) at the current command."""
        cmd = self.live.command
        if self.model is None:
            self.live.disturbance = {"why": self.model_problem}
        elif cmd is None or cmd.is_field_off:
            self.live.disturbance = {"why": "field off"}
        else:
            u = cmd.frequency_hz * np.array([[math.cos(cmd.heading_rad), math.sin(cmd.heading_rad)]])
            mean, std = self.model.disturbance(u)
            self.live.disturbance = {
                "unit": self.model.velocity_unit,
                "gp": self.model.has_gp,
                "mean": np.round(mean[0], 3).tolist(),
                "std": np.round(std[0], 3).tolist(),
            }

    def _load_obstacle_file(self) -> str:
        """Draw the rig's obstacle file ([dashboard] obstacles); why it cannot be used ("" if it can)."""
        if not self.obstacles_file:
            return ""
        try:
            circles, polygons = load_obstacles(self.obstacles_file)
        except ValueError as exc:
            log.warning("%s", exc)
            return str(exc)
        self.live.set_obstacles(
            "file", [(*c.center_um, c.radius_um) for c in circles], [p.vertices_um for p in polygons]
        )
        return ""

    def _hello(self) -> dict:
        control = self.rig.control
        return {
            "rig": self.rig.name,
            "simulated": self.rig.simulated,
            "shapes": list(SHAPES),
            "controller": control.script and f"script {control.script}" or f"mpc {control.mode}",
            "mpc_modes": list(MPC_MODES),
            "model": control.model or None,
            "dt_s": control.dt_s,
            "online": control.online,
            "robot_radius_um": control.robot_radius_um,
            "detector": self.detector_settings,
            "detector_inputs": _number_inputs(DetectorSettings),
        }


def _number_inputs(section: type) -> dict:
    """Each setting's bounds and doc from its one definition, for the page's number inputs (the vision
    node checks the values again by the same definition)."""
    inputs = {}
    for f in fields(section):
        low = f.metadata.get("minimum")
        low = f.metadata.get("above") if low is None else low
        inputs[f.name] = {
            "min": low,
            "max": f.metadata.get("maximum"),
            "step": 1 if isinstance(f.default, int) else 0.01,
            "doc": f.metadata.get("doc", ""),
        }
    return inputs


def _load_model(path: str):
    """The rig's learned model for the disturbance display, or (None, why not)."""
    if not path:
        return None, "no model in the rig file ([control] model)"
    from ..learning.model import CellbotModel

    try:
        return CellbotModel.load(path), ""
    except (OSError, ValueError) as exc:
        return None, f"cannot load model {path}: {exc}"


def _points_px(points) -> np.ndarray:
    """A drawn polyline from the page: (n, 2) finite image pixels, at least two."""
    points_px = np.asarray(points, dtype=float)
    if (
        points_px.ndim != 2
        or points_px.shape[1] != 2
        or len(points_px) < 2
        or not np.all(np.isfinite(points_px))
    ):
        raise ValueError("points_px is a list of at least two [x, y] image pixels")
    return points_px


def _length_um(points_um: np.ndarray) -> float:
    return float(np.hypot(*np.diff(points_um, axis=0).T).sum())
