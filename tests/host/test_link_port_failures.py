"""A port that fails while the link opens it: the link reopens it later, it never dies."""

import dataclasses

import serial

from cellbot.bus.local_bus import LocalBus
from cellbot.bus.messages import FirmwareStatus
from cellbot.nodes.link import REOPEN_INTERVAL_S, LinkNode
from cellbot.rig import load_rig


class StuckPort:
    """A port nobody reads: every write times out, as a full pty's does."""

    in_waiting = 0

    def __init__(self):
        self.closed = False

    def write(self, data):
        raise serial.SerialTimeoutException("Write timeout")

    def read(self, n):
        return b""

    def flush(self):
        pass

    def close(self):
        self.closed = True


def test_a_write_timeout_on_open_closes_the_port_and_tries_again_later():
    now_ns = [0]
    rig = load_rig()
    rig = dataclasses.replace(rig, serial=dataclasses.replace(rig.serial, port="stuck"))
    opened: list[StuckPort] = []

    def open_port(name, baud):
        opened.append(StuckPort())
        return opened[-1]

    bus = LocalBus(rig.bus, clock_ns=lambda: now_ns[0])
    statuses = bus.subscribe(FirmwareStatus, newest_only=True)
    link = LinkNode(rig, bus, open_port=open_port)
    link.setup()
    link.process_pending()  # opens, HELLO times out: no exception leaves the node
    assert len(opened) == 1 and opened[0].closed and link.port is None
    status = statuses.get(0)
    assert status is not None and "Write timeout" in link.session.detail
    now_ns[0] += int(REOPEN_INTERVAL_S * 1e9) + 1
    link.process_pending()
    assert len(opened) == 2  # tried again after the reopen interval
