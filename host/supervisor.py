"""The supervisor (`cellbot up`): the bus router, the nodes' parent, and the rig's safe stop.

It opens the bus as its router, starts `cellbot sim` first on a simulated rig
(handing the pty it prints to the link through CELLBOT_SERIAL_PORT), then every
node of `supervisor.nodes` as a child process (`cellbot node NAME --rig FILE`).
It watches each node's liveliness token, heartbeat and process, the vision
detections and the link's FirmwareStatus (SafetyMonitor, pure). Whenever a rule
fails it publishes a field-off FieldRequest (source "supervisor"), which the link
obeys over any controller command, and it keeps publishing SupervisorStatus
with safe = True and the reason until every rule holds again; safe = False
releases the link. It starts safe: the field stays off until every node runs,
the driver is connected and vision has found the cellbot. An OperatorStop (the
dashboard's STOP button) is a rule too: it holds until an operator releases it.
Dead nodes are not restarted (the operator sees why in `cellbot status` and
restarts the rig). A node's heartbeat warning (the recorder's "recording
stopped: disk nearly full") is logged once and reported in SupervisorStatus;
the rig runs on.

Time: with `[supervisor] clock = "simulated"` (a simulated rig) the supervisor, the
simulator and every node but the recorder and the dashboard (WALL_CLOCK_NODES) run on
the simulator's clock on the bus (cellbot.bus.clock): the simulator steps only when
they have all done their part of a step, so every timeout here (silence, detection,
status period) is simulated time. The recorder and the dashboard stay on wall time for
their own flushing and streaming; their heartbeats are judged on it.

The children never outlive it: they run in its process group with SIGINT
ignored (a Ctrl-C in the terminal reaches the supervisor alone, which stops
them in order), and each follows it through CELLBOT_SUPERVISOR_PID
(supervised_process.py: follow_supervisor): when the supervisor dies, even by SIGKILL,
the kernel sends each child SIGTERM and the link sends STOP on its way out.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .bus.clock import clock_for
from .bus.messages import (
    Detection,
    FieldRequest,
    FirmwareStatus,
    NodeHeartbeat,
    OperatorStop,
    SupervisorStatus,
)
from .bus.zenoh_bus import Bus, Inbox
from .link.command_gate import SUPERVISOR_SOURCE
from .nodes.link import PORT_ENV
from .nodes.realtime import PRIORITY_ENV
from .rig import RigConfig, SafetySettings
from .supervised_process import CLOCK_ENV, SUPERVISOR_PID_ENV

log = logging.getLogger("cellbot.supervisor")

SIM_START_TIMEOUT_S = 60.0
CHILD_STOP_TIMEOUT_S = 5.0
PROCESS_POLL_S = 0.2  # wall time: how often the children are checked for having exited
# Observers that do not act on time stay on the wall clock under a simulated clock: the recorder
# (flushes) and the dashboard (streams to a browser in real time).
WALL_CLOCK_NODES = ("recorder", "dashboard")


@dataclass(frozen=True)
class Verdict:
    safe: bool  # True: the field is held off
    reason: str
    nodes: dict


@dataclass
class _NodeHealth:
    token: bool = False
    heartbeat_s: float | None = None
    exited: str = ""
    was_alive: bool = False


@dataclass
class SafetyMonitor:
    """The safe-stop rules, pure: feed it what the bus and the processes say, ask `evaluate(now)`."""

    nodes: list[str]
    safety: SafetySettings = field(default_factory=SafetySettings)
    watch_vision: bool = True
    watch_link: bool = True
    # nodes whose heartbeats come in wall time (given to evaluate as wall_s)
    wall_nodes: frozenset = frozenset()

    def __post_init__(self) -> None:
        self._health = {name: _NodeHealth() for name in self.nodes}
        self._found_once = False
        self._lost_frames = 0
        self._link_state = "disconnected"
        self._link_detail = ""
        self._other_failure = ""
        self._detection_s: float | None = None
        self._operator_stop = ""
        self.warnings: dict[str, str] = {}  # node -> standing warning; the rig runs on with it

    def alive(self, node: str, is_alive: bool) -> None:
        if node in self._health:
            health = self._health[node]
            health.token = is_alive
            health.was_alive |= is_alive

    def heartbeat(self, node: str, now_s: float, warning: str = "") -> bool:
        """A node's heartbeat and its standing warning; True when the warning is new (to log it once)."""
        if node in self._health:
            self._health[node].heartbeat_s = now_s
        new = bool(warning) and self.warnings.get(node) != warning
        if warning:
            self.warnings[node] = warning
        else:
            self.warnings.pop(node, None)
        return new

    def exited(self, node: str, how: str) -> None:
        if node in self._health:
            self._health[node].exited = how
        else:
            self._other_failure = f"{node} {how}"

    def operator(self, stop: bool, reason: str) -> None:
        """An operator's STOP latches until an operator releases it (stop = False)."""
        self._operator_stop = (reason or "operator") if stop else ""

    def detection(self, found: bool, lost_frames: int, now_s: float | None = None) -> None:
        self._found_once |= found
        self._lost_frames = 0 if found else lost_frames
        if now_s is not None:
            self._detection_s = now_s

    def firmware(self, link: str, detail: str) -> None:
        self._link_state, self._link_detail = link, detail

    def node_states(self, now_s: float, wall_s: float | None = None) -> dict:
        silent_s = self.safety.node_silent_ms / 1000
        states = {}
        for name, h in self._health.items():
            node_now_s = wall_s if wall_s is not None and name in self.wall_nodes else now_s
            if h.exited or (h.was_alive and not h.token):
                states[name] = "dead"
            elif not h.token or h.heartbeat_s is None:
                states[name] = "starting"
            elif node_now_s - h.heartbeat_s > silent_s:
                states[name] = "silent"
            else:
                states[name] = "alive"
        return states

    def evaluate(self, now_s: float, wall_s: float | None = None) -> Verdict:
        """The verdict at `now_s`; `wall_s` is now for the `wall_nodes` (now_s when None)."""
        states = self.node_states(now_s, wall_s)
        problem = self._problem(states, now_s)
        return Verdict(bool(problem), problem, states)

    def _problem(self, states: dict, now_s: float) -> str:
        if self._operator_stop:
            return f"operator STOP ({self._operator_stop})"
        if self._other_failure:
            return self._other_failure
        for name, state in states.items():
            if state == "dead":
                how = self._health[name].exited
                return f"node {name} died" + (f" ({how})" if how else " (its liveliness token vanished)")
        silent = [n for n, s in states.items() if s == "silent"]
        if silent:
            return f"node(s) {', '.join(silent)} silent for more than {self.safety.node_silent_ms} ms"
        starting = [n for n, s in states.items() if s == "starting"]
        if starting:
            return f"waiting for node(s) {', '.join(starting)}"
        if self.watch_link and "link" in states and self._link_state != "connected":
            return f"coil driver {self._link_state}" + (f": {self._link_detail}" if self._link_detail else "")
        detects = "vision" in states or "camera" in states  # the camera node runs vision inline
        if self.watch_vision and detects and self.safety.on_vision_lost == "stop":
            if not self._found_once:
                return "vision has not found the cellbot yet"
            timeout_s = self.safety.detection_timeout_ms / 1000
            if self._detection_s is not None and now_s - self._detection_s > timeout_s:
                return f"no detection for more than {self.safety.detection_timeout_ms} ms (camera frames stopped?)"
            if self._lost_frames >= self.safety.vision_lost_frames:
                return f"vision lost the cellbot for {self._lost_frames} frames"
        return ""


# ---- processes ----------------------------------------------------------------------------


def supervised_nodes(rig: RigConfig, sim_camera: bool = False) -> list[str]:
    """supervisor.nodes, plus the camera node when [camera] names a real source (a simulated
    camera, `sim` or `--sim-camera`, publishes its own frames), plus the dashboard when
    [dashboard] enabled (then its STOP button is a node like any other: losing it stops the field).
    A camera node with [camera] inline_vision runs vision and the estimator itself: their nodes stay out."""
    nodes = list(rig.supervisor.nodes)
    if sim_camera:
        nodes = [n for n in nodes if n != "camera"]
    elif rig.camera.source != "sim" and "camera" not in nodes:
        nodes.insert(0, "camera")
    if "camera" in nodes and rig.camera.inline_vision:
        nodes = [n for n in nodes if n not in ("vision", "estimator")]
    if rig.dashboard.enabled and "dashboard" not in nodes:
        nodes.append("dashboard")
    return nodes


def cellbot_command(*args: str) -> list[str]:
    """The command line of a cellbot subcommand, run by this interpreter."""
    return [sys.executable, "-m", "cellbot.cli", *args]


def simulator_args(
    rig_file: str, follow_scenario: str | None = None, followers: list[str] | None = None
) -> tuple[list[str], str]:
    """`cellbot sim` (scenario and firmware from the rig file's [sim], frames published as a client
    of this router) and the line it prints when ready ("serial port: <pty>"); in lockstep with
    `followers` on the simulated clock when given. With `follow_scenario` ("" for the rig file's
    scenario) it follows the rig's real driver instead (`--follow-driver`, ready at "following:")."""
    args = ["sim", "--rig", rig_file, "--bus", "peer"]
    if follow_scenario is None:
        return args + (["--lockstep-with", ",".join(followers)] if followers else []), "serial port:"
    return args + ["--follow-driver"] + (
        ["--scenario", follow_scenario] if follow_scenario else []
    ), "following:"


def node_env(rig: RigConfig, name: str, env: dict) -> dict:
    """A node's environment: the real-time priority to ask for when [supervisor] realtime names it,
    and the simulated clock when it follows the simulator."""
    priority = rig.supervisor.priority_of(name)
    env = env if priority is None else {**env, PRIORITY_ENV: str(priority)}
    return {**env, CLOCK_ENV: "simulated"} if on_simulated_clock(rig, name) else env


def on_simulated_clock(rig: RigConfig, name: str) -> bool:
    """Whether this node (or "supervisor") runs on the simulator's clock."""
    return rig.supervisor.clock == "simulated" and name not in WALL_CLOCK_NODES


def clock_followers(rig: RigConfig, nodes: list[str]) -> list[str]:
    """Who the simulator waits for at every step: the supervisor and the nodes on its clock."""
    return [n for n in ["supervisor", *nodes] if on_simulated_clock(rig, n)]


def start_child(args: list[str], env: dict, **popen) -> subprocess.Popen:
    """A child that follows this process (env SUPERVISOR_PID_ENV) and ignores SIGINT: Python
    keeps an ignored SIGINT ignored, so a Ctrl-C in the terminal reaches the supervisor alone."""
    with _sigint_ignored():
        return subprocess.Popen(
            cellbot_command(*args), env={**env, SUPERVISOR_PID_ENV: str(os.getpid())}, **popen
        )


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored for the children started inside; blocked too, so that a Ctrl-C meanwhile
    stays pending (Linux never discards a blocked signal) and reaches the restored handler."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal dispositions belong to the main thread (a supervisor run by a test)
        return
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def wait_for_simulator(
    proc: subprocess.Popen, ready: str, stopping: threading.Event, *, log_file=None
) -> str | None:
    """What `cellbot sim` prints after `ready` (the pty path; its output goes on to the log), or
    None when `stopping` is set first. RuntimeError when it exits or stays silent."""
    lines: queue.Queue = queue.Queue()
    threading.Thread(
        target=_copy_lines, args=(proc.stdout, lines, log_file or sys.stdout, ready), daemon=True
    ).start()
    deadline = time.monotonic() + SIM_START_TIMEOUT_S
    seen: list[str] = []
    while time.monotonic() < deadline and not stopping.is_set():
        try:
            line = lines.get(timeout=0.1)
        except queue.Empty:
            continue
        if line is None:
            break
        seen.append(line.rstrip())
        if line.startswith(ready):
            return line.split(":", 1)[1].strip()
    if stopping.is_set():
        return None
    raise RuntimeError(f"`cellbot sim` did not print {ready!r}: " + " | ".join(seen[-5:] or ["no output"]))


def _copy_lines(source, lines: queue.Queue, sink, ready: str) -> None:
    """Hands lines to `lines` up to the `ready` line, then copies them to `sink`."""
    is_ready = False
    for line in source:
        if is_ready:
            sink.write(line)
            sink.flush()
        else:
            lines.put(line)
            is_ready = line.startswith(ready)
    if not is_ready:
        lines.put(None)


def stop_process(proc: subprocess.Popen, timeout_s: float = CHILD_STOP_TIMEOUT_S) -> None:
    """SIGTERM, then SIGKILL after timeout_s."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout_s)


class Supervisor:
    """Runs the rig until `stopping` is set (SIGTERM/SIGINT in `cellbot up`).

    `sim_camera` (driver bring-up: a scenario name, "" for the rig file's): the real driver on
    the rig's serial port, and `cellbot sim --follow-driver` as camera and cellbot."""

    def __init__(self, rig: RigConfig, rig_file: str | Path, *, log_file=None, sim_camera: str | None = None):
        self.rig = rig
        self.rig_file = str(rig_file)
        self.log_file = log_file
        self.sim_camera = sim_camera
        self.stopping = threading.Event()
        self.nodes = supervised_nodes(rig, sim_camera is not None)
        self.simulated_clock = on_simulated_clock(rig, "supervisor")
        wall_nodes = frozenset(
            n for n in self.nodes if self.simulated_clock and not on_simulated_clock(rig, n)
        )
        self.monitor = SafetyMonitor(self.nodes, rig.safety, wall_nodes=wall_nodes)
        self.children: dict[str, subprocess.Popen] = {}
        self.verdict = Verdict(True, "starting", {})
        self.priority = ""  # what `cellbot up` got for this process (cellbot.nodes.realtime), for the status

    def run(self) -> None:
        with Bus(self.rig.bus, "supervisor", as_router=True, clock=clock_for(self.simulated_clock)) as bus:
            self._clock = bus.clock
            self._events = Inbox(10_000, bus.clock)
            bus.watch_alive(lambda node, alive: self._events.put(("alive", node, alive)))
            bus.subscribe(
                NodeHeartbeat, suffix="*", callback=lambda m: self._events.put(("beat", m.node, m.warning))
            )
            bus.subscribe(
                Detection, callback=lambda m: self._events.put(("detection", m.found, m.lost_frames))
            )
            bus.subscribe(FirmwareStatus, callback=lambda m: self._events.put(("firmware", m.link, m.detail)))
            bus.subscribe(OperatorStop, callback=lambda m: self._events.put(("operator", m.stop, m.source)))
            self._status = bus.publisher(SupervisorStatus)
            self._stop = bus.publisher(FieldRequest)
            self._publish(self.verdict)
            watcher = threading.Thread(target=self._watch_processes, name="supervisor-children", daemon=True)
            try:
                self._start_children()
                watcher.start()
                self._watch()
            finally:
                self._shutdown()

    def _start_children(self) -> None:
        """The simulator (simulated rigs), then every node; stops early when `stopping` is set
        (Ctrl-C during start-up), and `run` stops whatever had started."""
        env = dict(os.environ)
        if self.sim_camera is not None or self.rig.simulated:
            followers = clock_followers(self.rig, self.nodes) if self.simulated_clock else None
            args, ready = simulator_args(self.rig_file, self.sim_camera, followers)
            self.children["sim"] = start_child(
                args, env, stdout=subprocess.PIPE, stderr=self.log_file, text=True, bufsize=1
            )
            said = wait_for_simulator(self.children["sim"], ready, self.stopping, log_file=self.log_file)
            if said is None:
                return
            if self.sim_camera is not None:
                log.info("simulated camera and cellbot follow the driver on %s", self.rig.serial.port)
            else:
                env[PORT_ENV] = said
                log.info("simulator serves the driver on %s", said)
        for name in self.nodes:
            if self.stopping.is_set():
                return
            self.children[name] = start_child(
                ["node", name, "--rig", self.rig_file],
                node_env(self.rig, name, env),
                stdout=self.log_file,
                stderr=self.log_file,
            )
            log.info("started node %s (pid %d)", name, self.children[name].pid)

    def _watch(self) -> None:
        period_s = self.rig.supervisor.status_period_ms / 1000
        next_status_s = self._clock.now_s()
        while not self.stopping.is_set():
            event = self._events.get(max(0.0, next_status_s - self._clock.now_s()))
            now = self._clock.now_s()
            for item in ([event] if event else []) + self._events.drain():
                self._apply(item, now)
            verdict = self.monitor.evaluate(now, time.monotonic())
            # simulated time waits for every node to be up: when they come up is wall time
            self._clock.hold("starting" in verdict.nodes.values())
            if verdict.safe != self.verdict.safe or verdict.reason != self.verdict.reason:
                log.warning(
                    "%s: %s", "SAFE STOP" if verdict.safe else "running", verdict.reason or "all rules hold"
                )
                self.verdict = verdict
                self._publish(verdict)
                next_status_s = now + period_s
            elif now >= next_status_s:
                self.verdict = verdict
                self._status.put(self._status_message(verdict))
                next_status_s = now + period_s

    def _watch_processes(self) -> None:
        """On wall time, also while simulated time stands still (a follower that never started)."""
        reported: set[str] = set()
        while not self.stopping.wait(PROCESS_POLL_S):
            for name, proc in list(self.children.items()):
                code = proc.poll()
                if code is not None and name not in reported:
                    reported.add(name)
                    self._events.put(("exited", name, f"exit code {code}"))
        self._events.put(("stopping", "", ""))  # wakes the watch loop, whatever time it waits for

    def _apply(self, item, now: float) -> None:
        kind, a, b = item
        if kind == "alive":
            self.monitor.alive(a, b)
        elif kind == "exited":
            self.monitor.exited(a, b)
        elif kind == "beat":
            beat_s = time.monotonic() if a in self.monitor.wall_nodes else now
            if self.monitor.heartbeat(a, beat_s, b):
                log.warning("node %s: %s", a, b)
        elif kind == "detection":
            self.monitor.detection(a, b, now)
        elif kind == "firmware":
            self.monitor.firmware(a, b)
        elif kind == "operator":
            self.monitor.operator(a, b)

    def _publish(self, verdict: Verdict) -> None:
        """Stop first (the link obeys it at once), then the status that holds or releases the link."""
        if verdict.safe:
            self._stop.put(FieldRequest(source=SUPERVISOR_SOURCE, reason=verdict.reason))
        self._status.put(self._status_message(verdict))

    def _status_message(self, verdict: Verdict) -> SupervisorStatus:
        return SupervisorStatus(
            safe=verdict.safe,
            reason=verdict.reason,
            nodes=verdict.nodes,
            warnings=self.monitor.warnings,
            priority=self.priority,
        )

    def _shutdown(self) -> None:
        self._publish(Verdict(True, "supervisor shutting down", self.verdict.nodes))
        for name in reversed(list(self.children)):  # controller first, recorder (and the simulator) last
            if name != "sim":
                stop_process(self.children[name])
        if "sim" in self.children:
            stop_process(self.children["sim"])
