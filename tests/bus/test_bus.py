"""Bus messages round-trip; the Zenoh adapter delivers them between real processes."""

import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from cellbot.bus.messages import BusMessageError, Detection, FieldCommand, Frame, FirmwareStatus
from cellbot.bus.zenoh_bus import Bus, BusConfig


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def config():
    return BusConfig(rig="test", router=f"tcp/127.0.0.1:{free_port()}", lease_ms=500)


def test_json_messages_round_trip():
    msg = FirmwareStatus(t_ns=5, seq=2, link="connected", state="ACTIVE", counters={"crc_errors": 3})
    assert FirmwareStatus.decode(msg.encode()) == msg


def test_frame_round_trip_without_text_encoding():
    pix = np.arange(12, dtype=np.uint8).reshape(3, 4)
    out = Frame.decode(Frame(7, 1, pix, roi_x=10, roi_y=20).encode())
    assert (out.t_ns, out.seq, out.roi_x, out.roi_y) == (7, 1, 10, 20)
    np.testing.assert_array_equal(out.pixels, pix)


@pytest.mark.parametrize("payload", [b"", b"{", b'{"v": 99}', b"[1,2]", b"\xff\xfe"])
def test_bad_payloads_raise_bus_message_error(payload):
    with pytest.raises(BusMessageError):
        Detection.decode(payload)
    with pytest.raises(BusMessageError):
        Frame.decode(payload)


def test_publish_subscribe_between_sessions(config):
    with Bus(config, "router", as_router=True) as router, Bus(config, "b") as b:
        inbox = b.subscribe(FieldCommand)
        pub = router.publisher(FieldCommand)
        deadline = time.monotonic() + 10
        got = None
        while got is None and time.monotonic() < deadline:
            pub.put(FieldCommand(frequency_hz=2.0, heading_rad=0.1, amplitude=0.5, stop=False, source="t"))
            got = inbox.get(timeout_s=0.1)
        assert got is not None and got.frequency_hz == 2.0 and got.seq >= 1 and got.t_ns > 0


def test_two_nodes_hear_each_other_through_the_router(config):
    with Bus(config, "router", as_router=True), Bus(config, "a") as a, Bus(config, "b") as b:
        inbox = b.subscribe(FieldCommand)
        pub = a.publisher(FieldCommand)
        deadline = time.monotonic() + 10
        got = None
        while got is None and time.monotonic() < deadline:
            pub.put(FieldCommand(frequency_hz=1.0, stop=False))
            got = inbox.get(timeout_s=0.1)
        assert got is not None and got.frequency_hz == 1.0


def test_node_without_router_gets_a_clear_error(config):
    from cellbot.bus.zenoh_bus import BusUnavailable

    with pytest.raises(BusUnavailable, match="start `cellbot up"):
        Bus(config, "lonely", connect_timeout_s=0.2)


def test_liveliness_reports_killed_process(config):
    events = []
    with Bus(config, "supervisor", as_router=True) as sup:
        sup.watch_alive(lambda node, alive: events.append((node, alive)))
        code = (
            "import sys, time; from cellbot.bus.zenoh_bus import Bus, BusConfig; "
            f"b = Bus(BusConfig(rig='test', router={config.router!r}), 'victim'); b.declare_alive(); "
            "print('up', flush=True); time.sleep(60)"
        )
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip() == "up"
            deadline = time.monotonic() + 10
            while ("victim", True) not in events and time.monotonic() < deadline:
                time.sleep(0.01)
            assert ("victim", True) in events
            os.kill(proc.pid, signal.SIGKILL)
            deadline = time.monotonic() + 10
            while ("victim", False) not in events and time.monotonic() < deadline:
                time.sleep(0.01)
            assert ("victim", False) in events
        finally:
            proc.kill()
            proc.wait()
