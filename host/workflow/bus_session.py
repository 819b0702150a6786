"""Workflow jobs on a live stack: the controller node runs them, the CLI asks and waits.

`BusExecutor.run(spec)` sends the job to the controller node's `svc/controller/job`
service, follows its JobStatus messages (progress), and loads the run log the
node wrote. The node and the CLI must see the same file system for the log
(one machine, or a shared folder: docs/bus.md). The job belongs to this client:
it holds a liveliness token `client/<id>` for as long as it lives, and the
controller aborts the job when the token vanishes (the process killed, the
terminal closed); Ctrl-C asks for the abort at once and waits for it.
`abort_job` is `cellbot abort`'s side. `observation_from_state` is the node's
side: the newest RobotState as the Observation an Experiment steps on.
"""

from __future__ import annotations

import json
import math
import time
import uuid
from dataclasses import dataclass, replace

import numpy as np

from ..bus.messages import JobStatus, ModelUpdate, RobotState
from ..bus.zenoh_bus import Bus, BusUnavailable
from ..errors import UserError
from ..rig import RigConfig
from .jobs import JobSpec, Progress
from .runlog import RunLog
from .session import Observation

JOB_SERVICE = "controller/job"
ABORT_SERVICE = "controller/abort"
CLIENT_TOKENS = "client"  # liveliness tokens client/<owner> of the clients that started jobs
ABORT_CONFIRM_S = 5.0  # how long an abort waits for the controller's "failed"
STATE_MAX_AGE_S = 0.5  # an older state is not a measurement of now
START_TIMEOUT_S = 60.0  # the rig must become safe to run (supervisor) within this
ANNOUNCE_TIMEOUT_S = 5.0  # a running controller subscribes to the model topic within this
DELIVERY_S = 0.5  # the session stays open this long after the put, so that it is delivered
NAN2 = np.array([math.nan, math.nan])


class JobFailed(UserError):
    """The controller refused or aborted a job; the message says why."""


class JobInterrupted(KeyboardInterrupt):
    """Ctrl-C during a live job; the message says whether the controller confirmed the abort."""


def observation_from_state(
    state: RobotState | None, now_ns: int, driver_state: str = "UNKNOWN", *, new: bool = True
) -> Observation:
    """The newest state as an Observation; stale or invalid counts as not found, and so does a state
    that is not `new` (none came for this period: the camera dropped the frame), so that a repeated
    position never passes for a measurement of now."""
    if state is None:
        return Observation(now_ns * 1e-9, NAN2, NAN2, False, False, NAN2, driver_state)
    fresh = new and (now_ns - state.t_ns) * 1e-9 <= STATE_MAX_AGE_S
    found = bool(state.valid and fresh and math.isfinite(state.x_um))
    return Observation(
        now_ns * 1e-9,
        np.array([state.x_um, state.y_um]),
        np.array([state.vx_um_s, state.vy_um_s]),
        found,
        found,
        NAN2,
        driver_state,
    )


def announce_model(rig: RigConfig, path: str) -> str:
    """Publish a model file on the rig's `model` topic for its running controller; what happened, in words."""
    try:
        with Bus(rig.bus, "workflow") as bus:
            publisher = bus.publisher(ModelUpdate)
            if not publisher.wait_for_subscriber(ANNOUNCE_TIMEOUT_S):
                return f"no controller of rig {rig.name} listens on {publisher.key}; it loads [control] model at start"
            publisher.put(ModelUpdate(path=path, source="learn fit"))
            time.sleep(DELIVERY_S)
    except BusUnavailable:
        return f"no `cellbot up` runs rig {rig.name}; a controller loads [control] model at start"
    return f"announced on {publisher.key}: the running controller uses it now (`cellbot status` shows it)"


@dataclass
class JobReply:
    """The controller's answer to a job request."""

    accepted: bool
    job_id: str = ""
    error: str = ""

    def encode(self) -> bytes:
        return json.dumps(self.__dict__).encode()

    @classmethod
    def decode(cls, payload: bytes) -> JobReply:
        return cls(**json.loads(payload))


class BusExecutor:
    """Runs jobs in the controller node of the live stack the rig file names."""

    def __init__(self, rig: RigConfig, *, poll_s: float = 0.2):
        self.rig = rig
        self.poll_s = poll_s
        self.owner = uuid.uuid4().hex[:12]
        self.bus = Bus(rig.bus, "workflow")
        self.bus.declare_token(f"{CLIENT_TOKENS}/{self.owner}")
        self.status = self.bus.subscribe(JobStatus, depth=1024)

    def run(self, spec: JobSpec, on_period: Progress | None = None) -> RunLog:
        reply_bytes = self.bus.request(
            JOB_SERVICE, replace(spec, owner=self.owner).to_json().encode(), timeout_s=5.0
        )
        if reply_bytes is None:
            raise _no_controller(self.bus, JOB_SERVICE)
        reply = JobReply.decode(reply_bytes)
        if not reply.accepted:
            raise JobFailed(f"the controller refused the job: {reply.error}")
        try:
            return self._follow(spec, reply.job_id, on_period)
        except KeyboardInterrupt:
            try:
                confirmed = abort_job(self.bus, self.status, reply.job_id)
            except JobFailed:
                confirmed = None
            raise JobInterrupted(
                f"job {spec.kind} aborted, field off"
                if confirmed
                else f"asked the controller to abort job {spec.kind}; no confirmation: "
                "check with `cellbot status`"
            ) from None

    def _follow(self, spec: JobSpec, job_id: str, on_period: Progress | None) -> RunLog:
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            status = self.status.get(timeout_s=self.poll_s)
            if status is not None and status.job_id == job_id:
                if status.state == "running":
                    deadline = time.monotonic() + 10 * STATE_MAX_AGE_S + 5.0
                    if on_period is not None:
                        on_period(status.k, status.total)
                elif status.state == "done":
                    if on_period is not None:
                        on_period(status.total, status.total)
                    return RunLog.load(status.log_path)
                elif status.state == "failed":
                    raise JobFailed(f"job {spec.kind} failed in the controller: {status.error}")
            if time.monotonic() > deadline:
                self.bus.request(ABORT_SERVICE, job_id.encode(), timeout_s=1.0)
                raise JobFailed(f"job {spec.kind}: no progress from the controller in time; aborted")

    def close(self) -> None:
        self.bus.close()

    def __enter__(self) -> BusExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _no_controller(bus: Bus, service: str) -> JobFailed:
    return JobFailed(
        f"no controller node answers on {bus.key('svc/' + service)}: "
        "is `cellbot up --rig ...` running with a controller node?"
    )


def abort_job(bus: Bus, statuses, job_id: str = "") -> JobReply | None:
    """Ask the controller to abort `job_id` (any job when empty) and wait for its "failed"
    JobStatus: the reply (accepted False when no such job runs), or None when the end is not
    confirmed in time. JobFailed when no controller answers."""
    reply_bytes = bus.request(ABORT_SERVICE, job_id.encode(), timeout_s=2.0)
    if reply_bytes is None:
        raise _no_controller(bus, ABORT_SERVICE)
    reply = JobReply.decode(reply_bytes)
    if not reply.accepted:
        return reply
    deadline = time.monotonic() + ABORT_CONFIRM_S
    while time.monotonic() < deadline:
        status = statuses.get(timeout_s=0.1)
        if status is not None and status.job_id == reply.job_id and status.state in ("failed", "done"):
            return reply
    return None
