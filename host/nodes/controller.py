"""The controller node: one FieldRequest every control period (control.dt_s).

Each period starts when a new RobotState arrives (the camera paces the loop, and
a frame's command leaves without waiting for a clock tick; cellbot.nodes.control_pacing
says when its window opens); without states it runs on the clock. A period that
starts more than PERIOD_SLACK_S after its deadline (a starved process) counts as a
missed deadline, shown by `cellbot status` and the dashboard.

What it commands, in order of precedence:
- a workflow job (`cellbot collect / track / iterate` against the live stack):
  requested on `svc/controller/job` (a cellbot.workflow.jobs.JobSpec), run as
  an Experiment one period per tick on the newest RobotState, progress on
  `controller/job`, run log written where the job says; `svc/controller/abort`
  stops it. A job waits until the supervisor lets the field on, and fails
  (field off, log kept) when the supervisor holds the field off mid-run. It
  belongs to the client that asked (JobSpec.owner, a liveliness token): when
  that token vanishes (the client's Ctrl-C or death) the job is aborted. A job
  that raises (its run log cannot be written, a bad path file) fails with the
  cause in its JobStatus; the node, and the next job, carry on.
- the rig file's `control.script`: a command script ("circular" training, or a
  script TOML), no model needed; its clock pauses while the supervisor holds
  the field off, so no step is lost.
- the rig file's `control.model`, or the newest model announced on the `model`
  topic (ModelUpdate, from `cellbot learn fit --rig RIG`): closed-loop MPC on
  ReferencePoint messages (topic `reference`; the newest point held over the
  horizon, so whoever publishes them — an operator's click, a path player — owns
  the path's timing); a point outside the rig file's [workspace] holds the field off.
- otherwise idle: field off, and the heartbeat says why. A lab's first day has
  no model: the controller idles, saying "no model yet: run collect circular,
  then learn fit", while jobs (circular collection first) run as usual. A model
  file that cannot drive this rig is refused with the reason, never fatal.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import threading
import uuid
from pathlib import Path
from typing import cast

import numpy as np

from ..bus.messages import FieldRequest, JobStatus, ModelUpdate, ReferencePoint, RobotState, SupervisorStatus
from ..bus.zenoh_bus import Inbox
from ..control.command import FieldCommand
from ..control.script import CommandScript, script_for
from ..errors import CellbotError
from ..workflow.bus_session import (
    ABORT_SERVICE,
    CLIENT_TOKENS,
    JOB_SERVICE,
    STATE_MAX_AGE_S,
    JobReply,
    observation_from_state,
)
from ..workflow.jobs import JobSpec, build_experiment, check_job
from .base import Node
from .control_pacing import ControlPacing
from .realtime import DeadlineCounter

log = logging.getLogger("cellbot.controller")

NO_MODEL = "no model yet: run collect circular, then learn fit"
JOB_START_TIMEOUT_S = 60.0  # a job waiting this long for the supervisor's all-clear fails
PERIOD_SLACK_S = 0.010  # a period started later than its deadline by more than this is a missed deadline


class ControllerNode(Node):
    NAME = "controller"

    def __init__(self, rig, bus):
        super().__init__(rig, bus)
        from ..errors import UserError

        cfg = rig.control
        self.script: CommandScript | None = None
        self.mpc = None
        self.idle_reason = NO_MODEL
        try:
            if cfg.script:
                self.script = script_for(cfg)
        except ValueError as exc:
            raise UserError(str(exc)) from None
        if not cfg.script and cfg.model and Path(cfg.model).exists():
            self._use_model(cfg.model, f"{rig.source or 'rig file'} [control] model")
        self.period_s = cfg.dt_s
        self._horizon = cfg.horizon
        self._lock = threading.Lock()  # _pending and _job, also read by the services on zenoh's thread
        self._pending: tuple[str, JobSpec] | None = None  # accepted, not yet started
        self._abort: queue.Queue = queue.Queue()  # (job_id, reason)
        self._gone_clients: set[str] = set()  # owners whose token vanished
        self._job = None  # (job_id, JobSpec, Experiment or None while waiting, start time)

    def setup(self) -> None:
        self.commands = self.bus.publisher(FieldRequest)
        self.job_status = self.bus.publisher(JobStatus)
        self.pacing = ControlPacing(self.period_s)
        self.periods = DeadlineCounter(PERIOD_SLACK_S)
        self.states = Inbox(1, self.bus.clock)
        self.bus.subscribe(RobotState, callback=self._on_state)
        self.references = self.bus.subscribe(ReferencePoint, newest_only=True)
        self.supervisor = self.bus.subscribe(SupervisorStatus, newest_only=True)
        self.models = self.bus.subscribe(ModelUpdate, newest_only=True)
        self.bus.serve(JOB_SERVICE, self._on_job_request)
        self.bus.serve(ABORT_SERVICE, self._on_abort_request)
        self.bus.watch_tokens(CLIENT_TOKENS, self._on_client_token)
        self._state: RobotState | None = None
        self._reference: ReferencePoint | None = None
        self._held = False
        self._reason_held = ""
        self._script_s = 0.0
        self._tick_s = self.clock()

    def _on_state(self, state: RobotState) -> None:
        """On zenoh's thread: counted for the pacing, kept newest only with its arrival time."""
        self.pacing.state_arrived()
        self.states.put((state, max(self.clock(), self._ahead_s(state))))

    def _ahead_s(self, state: RobotState) -> float:
        """On the simulated clock, the state's own time (-inf elsewhere): made from the simulator's frame
        of that time, it can come before that time's SimClock (the bus orders no two publishers)."""
        return state.t_ns * 1e-9 if self.bus.clock.follows_simulator else -math.inf

    def step(self) -> None:
        """One control period, started by a new RobotState (so a frame's command leaves at once),
        or by the clock when no state comes (then the stale state counts as lost)."""
        opens_s = self.pacing.opens_s()
        self.sleep(max(0.0, opens_s - self.clock()))
        deadline_s = self.pacing.deadline_s()
        fresh = self._next_state(opens_s, deadline_s)
        early_s = self._ahead_s(fresh) - self.clock() if fresh is not None else 0.0
        if early_s > 0:
            self.sleep(early_s)  # its period starts at its time, not before
        now = self.clock()
        if math.isfinite(deadline_s):
            self.periods.check(deadline_s, now)
            self.deadline_misses = self.periods.misses
        self.pacing.started(now, by_state=fresh is not None)
        self.run_period(fresh, now)

    def _next_state(self, opens_s: float, deadline_s: float) -> RobotState | None:
        """The state that starts this period: the held one, or with `fresh_only` the first to arrive
        after the window opened (the held one if none comes by the deadline)."""
        got = self.states.get(timeout_s=max(0.0, deadline_s - self.clock()))
        if got is not None and self.pacing.fresh_only and got[1] < opens_s:
            got = self.states.get(timeout_s=max(0.0, deadline_s - self.clock())) or got
        return got[0] if got is not None else None

    def run_period(self, fresh: RobotState | None, now: float) -> None:
        """One control period's work at `now`, with the new state if one started it; never waits
        (the live step waits for the state first, lockstep and tests call it directly)."""
        status = self.supervisor.get(0)
        if status is not None:
            self._held, self._reason_held = status.safe, status.reason
        self._state = fresh or self._state
        self._reference = self.references.get(0) or self._reference
        update = self.models.get(0)
        if update is not None:
            self._use_model(update.path, f"model announced by {update.source or 'someone'}")
        self._take_requests(now)
        if self._job is not None:
            self.commands.put(self._contained_job_step(now, new=fresh is not None))
        elif self.script is not None:
            if not self._held:
                self._script_s += now - self._tick_s
            self._tick_s = now
            self.commands.put(self._scripted())
        elif self.mpc is not None:
            self.commands.put(self._closed_loop(self.bus.clock_ns()))
        else:
            self.detail = f"idle: {self.idle_reason}"
            self.commands.put(FieldRequest(source=self.NAME, reason=f"controller idle: {self.idle_reason}"))
        if self.bus.clock.follows_simulator:  # nothing to do: simulated time waits for the next job
            with self._lock:
                self.bus.clock.hold(
                    self._job is None and self._pending is None and self.script is None and self.mpc is None
                )

    def teardown(self) -> None:
        if self._job is not None:
            self._end_job("failed", "controller shutting down")
        self.commands.put(FieldRequest(source=self.NAME, reason="controller shutting down"))

    def _use_model(self, path: str, where: str) -> None:
        """Drive closed loop with this model file from now on; one that cannot is refused, saying why."""
        try:
            self.mpc = _closed_loop_controller(self.rig, path)
        except ValueError as exc:
            self.warning = f"model refused: {where}: {exc}"
            log.warning("%s", self.warning)
            if self.mpc is None:
                self.idle_reason = f"{where}: {exc}; fix it, or run collect circular, then learn fit"
            return
        self.warning = ""
        log.info("closed loop with model %s (%s)", path, where)

    # ---- workflow jobs -----------------------------------------------------------

    def _on_job_request(self, payload: bytes) -> bytes:
        """On zenoh's thread: validate and queue; the node thread starts it."""
        try:
            spec = JobSpec.from_json(payload.decode())
        except (ValueError, TypeError, UnicodeDecodeError) as exc:
            return JobReply(False, error=f"not a job request ({exc})").encode()
        try:
            check_job(spec, self.rig)  # its files, path and speed, before anything moves
        except CellbotError as exc:
            return JobReply(False, error=str(exc)).encode()
        with self._lock:
            if self._job is not None or self._pending is not None:
                return JobReply(
                    False, error="a job is already running; abort it first (`cellbot abort`)"
                ).encode()
            job_id = uuid.uuid4().hex[:12]
            self._pending = (job_id, spec)
        self.bus.clock.hold(False)
        return JobReply(True, job_id=job_id).encode()

    def _on_abort_request(self, payload: bytes) -> bytes:
        """On zenoh's thread: abort the job named in the payload, or whichever runs when it is empty."""
        wanted = payload.decode(errors="replace")
        with self._lock:
            current = self._job[0] if self._job is not None else (self._pending[0] if self._pending else "")
        if not current or (wanted and wanted != current):
            error = f"job {wanted} is not running" if wanted else "no job is running"
            return JobReply(False, job_id=current, error=error).encode()
        self._abort.put((current, "aborted on request"))
        return JobReply(True, job_id=current).encode()

    def _on_client_token(self, owner: str, alive: bool) -> None:
        if not alive:
            self._gone_clients.add(owner)

    def _take_requests(self, now: float) -> None:
        with self._lock:
            if self._job is None and self._pending is not None:
                job_id, spec = self._pending
                self._job, self._pending = (job_id, spec, None, now), None
        while not self._abort.empty():
            job_id, reason = self._abort.get()
            if self._job is not None and self._job[0] == job_id:
                self._end_job("failed", reason)
        if self._job is not None and self._job[1].owner in self._gone_clients:
            self._end_job("failed", "the client that started it went away (Ctrl-C or its process ended)")

    def _contained_job_step(self, now: float, new: bool) -> FieldRequest:
        """A job's period (`new`: a state came for it); whatever it raises fails the job alone, with the
        cause, never the node."""
        try:
            return self._job_step(now, new)
        except Exception as exc:  # a job must not take the controller (and the rig) down
            return self._end_job("failed", _failure("job failed", exc))

    def _job_step(self, now: float, new: bool) -> FieldRequest:
        job_id, spec, experiment, started = self._job
        # a period without a new state (a dropped frame) is not found, as in lockstep: a repeated
        # position must not pass for a measurement of now
        obs = observation_from_state(self._state, self.bus.clock_ns(), new=new)
        if experiment is None:  # waiting for the supervisor's all-clear and a first state
            if now - started > JOB_START_TIMEOUT_S:
                return self._end_job(
                    "failed",
                    f"the rig did not become ready within {JOB_START_TIMEOUT_S:.0f} s "
                    f"(supervisor: {self._reason_held or 'no status'})",
                )
            if self._held or not obs.found:
                self._publish_job("waiting")
                return FieldRequest(source=self.NAME, reason="job waiting for the rig")
            try:
                experiment = build_experiment(spec, self.rig, obs.position_um)
            except (CellbotError, ValueError, OSError) as exc:
                return self._end_job("failed", str(exc))
            self._job = (job_id, spec, experiment, started)
        if experiment.done:  # the last period has passed, or a guard stopped the run
            return self._end_job("failed" if experiment.stopped else "done", experiment.stopped)
        if self._held:
            return self._end_job("failed", f"the supervisor holds the field off: {self._reason_held}")
        command = experiment.step(obs)
        self._publish_job("running")
        self.detail = f"job {spec.kind} {experiment.k}/{experiment.periods}"
        return field_request(command, self.NAME, f"job {spec.kind}")

    def _end_job(self, state: str, error: str) -> FieldRequest:
        job_id, spec, experiment, _ = self._job
        if experiment is not None:
            try:
                experiment.finish()
            except Exception as exc:  # the job fails, the node stays up
                state = "failed"
                error = "; ".join(
                    filter(None, [error, _failure(f"run log not written to {spec.log_path}", exc)])
                )
        self._publish_job(state, error)
        with self._lock:
            self._job = None
        return FieldRequest(source=self.NAME, reason=f"job {state}" + (f": {error}" if error else ""))

    def _publish_job(self, state: str, error: str = "") -> None:
        job_id, spec, experiment, _ = self._job
        reference = experiment.reference_um if experiment else (math.nan, math.nan)
        self.job_status.put(
            JobStatus(
                job_id=job_id,
                state=state,
                kind=spec.kind,
                log_path=spec.log_path,
                k=experiment.k if experiment else 0,
                total=experiment.periods if experiment else 0,
                error=error,
                reference_x_um=float(reference[0]),
                reference_y_um=float(reference[1]),
                **(experiment.learning_progress() if experiment else {}),
            )
        )

    # ---- rig-file modes ------------------------------------------------------------

    def _scripted(self) -> FieldRequest:
        script = cast(CommandScript, self.script)  # loaded in mode "script"
        step = script.at(self._script_s)
        if step is None:
            self.detail = "script finished"
            return FieldRequest(source=self.NAME, reason="script finished")
        self.detail = f"script {self._script_s:.1f} / {script.duration_s:.1f} s"
        return field_request(
            FieldCommand(step.frequency_hz, step.heading_rad, step.amplitude), self.NAME, "script"
        )

    def _closed_loop(self, now_ns: int) -> FieldRequest:
        state, reference = self._state, self._reference
        reason = ""
        if state is None or not state.valid:
            reason = "no valid robot state"
        elif (now_ns - state.t_ns) * 1e-9 > STATE_MAX_AGE_S:
            reason = f"robot state is {(now_ns - state.t_ns) * 1e-9:.2f} s old"
        elif reference is None:
            reason = "no reference point yet (publish ReferencePoint on the reference topic)"
        elif outside := self.rig.workspace.outside([(reference.x_um, reference.y_um)]):
            reason = f"reference refused: {outside}"
        if reason or state is None or reference is None:
            self.detail = reason
            return FieldRequest(source=self.NAME, reason=reason)
        refs = np.repeat([[reference.x_um, reference.y_um]], self._horizon, axis=0)
        result = self.mpc.step(np.array([state.x_um, state.y_um]), refs)
        self.detail = result.reason or f"{1e3 * result.solve_time_s:.2f} ms"
        return field_request(result.command, self.NAME, "mpc", result.reason)


def _failure(what: str, exc: Exception) -> str:
    """One line for the job's status and the node's log (the traceback too with CELLBOT_DEBUG=1)."""
    line = f"{what} ({type(exc).__name__}: {exc})"
    log.error("%s", line, exc_info=bool(os.environ.get("CELLBOT_DEBUG")))
    return line


def field_request(
    command: FieldCommand, source: str, reason: str, off_reason: str | None = None
) -> FieldRequest:
    """The control core's command as the bus message (the lockstep rig sends the workflow's commands so too)."""
    if command.is_field_off:
        return FieldRequest(source=source, reason=off_reason or f"{reason}: field off")
    return FieldRequest(
        frequency_hz=command.frequency_hz,
        heading_rad=command.heading_rad,
        amplitude=command.amplitude,
        source=source,
        reason=reason,
    )


def model_problem_for(rig, path: str) -> str:
    """Why this model file cannot drive this rig's controller ("" if it can)."""
    try:
        _closed_loop_controller(rig, path)
    except ValueError as exc:
        return str(exc)
    return ""


def _closed_loop_controller(rig, path: str):
    """The MPC with a learned model file (ValueError saying what is wrong with it)."""
    from ..control import MpcConfig, MpcController
    from ..learning.model import CellbotModel

    try:
        model = CellbotModel.load(path)
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot load model {path} ({exc})") from None
    config = MpcConfig.from_settings(
        rig.control, rig=rig.name, source=f"{rig.source or 'rig file'} [control]"
    )
    try:
        return MpcController(config, model)
    except ValueError as exc:
        raise ValueError(f"model {path}: {exc}") from None
