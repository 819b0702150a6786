"""What every node process shares: its bus session, liveliness, heartbeat, shutdown.

A node is one job (PX4 style) that talks only through bus topics. Subclasses
implement `setup()` (declare publishers and subscriptions) and `step()` (one
pass of the loop; it waits on its own inputs with a timeout so the heartbeat
keeps going). A node whose work is per message also offers `process_pending()`:
what has arrived, handled without waiting; its `step()` is a wait and then that,
so the lockstep rig (cellbot.workflow.lockstep) drives the very same code one
step at a time over an in-process bus. `run_node` runs one until SIGTERM, SIGHUP
or SIGINT, always closing the session so the interpreter can exit.

Time: every time a node reads (stamps, ages, staleness, heartbeats, periods) comes
from `clock()`, its bus's clock (cellbot.bus.clock): monotonic time live, the
simulator's in lockstep and under `cellbot up` with `[supervisor] clock =
"simulated"` (the supervisor sets CELLBOT_CLOCK for the node). Its waits in
`step()` go through the same clock (`sleep`, the bus's inboxes), so the node's code
is the same on either; lockstep never calls `step()`.

A node the supervisor started (CELLBOT_SUPERVISOR_PID set) follows it: on
Linux the kernel sends it SIGTERM when the supervisor dies (PR_SET_PDEATHSIG, supervised_process.py),
and every node checks its parent on each heartbeat as well (other systems, and
a supervisor that died before the request). Either way it stops as on SIGTERM:
teardown leaves its outputs safe (the link sends STOP), then a real-time node
gives its priority back: the interpreter's exit takes a node about 0.35 s of CPU
on the 2-core development machine, and at SCHED_FIFO, with every node stopping
at once, it kept every other process off both cores (the driver's emulator in
`cellbot sim` or in a test among them).
"""

from __future__ import annotations

import logging
import os
import signal
from typing import ClassVar

from ..bus.clock import clock_for
from ..bus.local_bus import LocalBus
from ..bus.messages import NodeHeartbeat
from ..bus.zenoh_bus import Bus
from ..rig import RigConfig
from ..supervised_process import CLOCK_ENV, drop_priority, follow_supervisor
from .realtime import priority_from_environment

HEARTBEAT_PERIOD_S = 0.1

log = logging.getLogger("cellbot.node")


class StopFlag:
    """A node's request to stop: set by a signal handler, its own loop or another thread.

    Not a threading.Event, whose set() takes a plain lock: a signal handler runs on the main thread
    between any two bytecodes, also inside a set() under way there (the parent check's, or an
    earlier SIGTERM's: a dying supervisor's PR_SET_PDEATHSIG comes once for each of its threads),
    and would wait for that lock forever. A bool needs none; the node's waits see it through its
    clock, which the handler releases."""

    def __init__(self) -> None:
        self._set = False

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set


class Node:
    NAME: ClassVar[str] = ""

    def __init__(self, rig: RigConfig, bus: Bus | LocalBus):
        self.rig = rig
        self.bus = bus
        self.stopping = StopFlag()
        self.steps = 0
        self.detail = ""
        self.warning = ""  # a standing problem the rig runs on with (the supervisor logs and reports it)
        self.deadline_misses = 0  # deadlines this node missed (a late heartbeat, a late control period)
        self.priority = ""  # the OS priority it was granted (cellbot.nodes.realtime), "" if none was asked
        self._heartbeat = bus.publisher(NodeHeartbeat, suffix=self.NAME)
        self._last_beat: float | None = None  # the first beat goes at once: on the simulated clock too
        self._beat_steps = 0
        self.supervisor_pid: int | None = None  # set by run_node: the node stops when its parent is gone

    def clock(self) -> float:
        """Now in seconds on the bus's clock."""
        return self.bus.clock_ns() * 1e-9

    def sleep(self, timeout_s: float) -> bool:
        """Wait `timeout_s` on the node's clock, or until it is stopping (True)."""
        return self.bus.clock.wait_for(self.stopping.is_set, timeout_s)

    def setup(self) -> None:
        """Declare publishers and subscriptions."""

    def step(self) -> None:
        """One pass of the node's loop; must return within about HEARTBEAT_PERIOD_S."""
        self.sleep(HEARTBEAT_PERIOD_S)

    def teardown(self) -> None:
        """Leave things safe (the link stops the field here)."""

    def run(self) -> None:
        self.setup()
        self.bus.declare_alive()
        try:
            self._beat()  # up before its first step, which may wait for simulated time to pass
            while not self.stopping.is_set():
                self.step()
                self.steps += 1
                self._beat()
        finally:
            self.teardown()

    def _beat(self) -> None:
        now = self.clock()
        if self._last_beat is None or now - self._last_beat >= HEARTBEAT_PERIOD_S:
            if self.supervisor_pid is not None and os.getppid() != self.supervisor_pid:
                log.warning("%s: the supervisor (pid %d) is gone; stopping", self.NAME, self.supervisor_pid)
                self.stopping.set()
            since_s = now - self._last_beat if self._last_beat is not None else 0.0
            rate = (self.steps - self._beat_steps) / since_s if since_s > 0 else 0.0
            self._heartbeat.put(
                NodeHeartbeat(
                    node=self.NAME,
                    loop_hz=rate,
                    detail=self.detail,
                    warning=self.warning,
                    deadline_misses=self.deadline_misses,
                    priority=self.priority,
                )
            )
            self._last_beat, self._beat_steps = now, self.steps


def run_node(node_cls: type[Node], rig: RigConfig, **kwargs) -> None:
    """Run one node in this process until SIGTERM, SIGHUP or SIGINT (or its supervisor's death).

    Under a supervisor SIGINT stays ignored: the supervisor alone answers the terminal's Ctrl-C."""
    stopping = StopFlag()
    clock = clock_for(os.environ.get(CLOCK_ENV) == "simulated")

    def stop(*_) -> None:
        stopping.set()
        clock.release()  # its condition's lock is re-entrant: safe in a handler that interrupts a wait

    stop_signals = [signal.SIGTERM, signal.SIGHUP]
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        stop_signals.append(signal.SIGINT)
    previous = {sig: signal.signal(sig, stop) for sig in stop_signals}
    supervisor_pid = follow_supervisor()
    priority = priority_from_environment()  # before the bus starts threads: they inherit it
    with Bus(rig.bus, node_cls.NAME, clock=clock) as bus:
        node = node_cls(rig, bus, **kwargs)
        node.stopping, node.supervisor_pid, node.priority = stopping, supervisor_pid, priority
        try:
            node.run()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            if priority:
                drop_priority()  # its outputs are safe: what is left must not starve the machine
