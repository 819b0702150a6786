"""What every node process shares: its bus session, liveliness, heartbeat, shutdown.

A node is one job (PX4 style) that talks only through bus topics. Subclasses
implement `setup()` (declare publishers and subscriptions) and `step()` (one
pass of the loop; it waits on its own inputs with a timeout so the heartbeat
keeps going). `run_node` runs one until SIGTERM/SIGINT, always closing the
session so the interpreter can exit.
"""

from __future__ import annotations

import signal
import threading
import time
from typing import ClassVar

from ..bus.messages import NodeHeartbeat
from ..bus.zenoh_bus import Bus
from ..rig import RigConfig

HEARTBEAT_PERIOD_S = 0.1


class Node:
    NAME: ClassVar[str] = ""

    def __init__(self, rig: RigConfig, bus: Bus):
        self.rig = rig
        self.bus = bus
        self.stopping = threading.Event()
        self.steps = 0
        self.detail = ""
        self.warning = ""  # a standing problem the rig runs on with (the supervisor logs and reports it)
        self._heartbeat = bus.publisher(NodeHeartbeat, suffix=self.NAME)
        self._last_beat = 0.0
        self._beat_steps = 0

    def setup(self) -> None:
        """Declare publishers and subscriptions."""

    def step(self) -> None:
        """One pass of the node's loop; must return within about HEARTBEAT_PERIOD_S."""
        self.stopping.wait(HEARTBEAT_PERIOD_S)

    def teardown(self) -> None:
        """Leave things safe (the link stops the field here)."""

    def run(self) -> None:
        self.setup()
        self.bus.declare_alive()
        try:
            while not self.stopping.is_set():
                self.step()
                self.steps += 1
                self._beat()
        finally:
            self.teardown()

    def _beat(self) -> None:
        now = time.monotonic()
        if now - self._last_beat >= HEARTBEAT_PERIOD_S:
            rate = (self.steps - self._beat_steps) / (now - self._last_beat) if self._last_beat else 0.0
            self._heartbeat.put(NodeHeartbeat(node=self.NAME, loop_hz=rate, detail=self.detail, warning=self.warning))
            self._last_beat, self._beat_steps = now, self.steps


def run_node(node_cls: type[Node], rig: RigConfig, **kwargs) -> None:
    """Run one node in this process until SIGTERM or SIGINT."""
    with Bus(rig.bus, node_cls.NAME) as bus:
        node = node_cls(rig, bus, **kwargs)

        def stop(*_):
            node.stopping.set()

        previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGTERM, signal.SIGINT)}
        try:
            node.run()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
