"""Bus messages round-trip; the Zenoh adapter delivers them between real processes."""

import os
import signal
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from cellbot.bus import zenoh_bus
from cellbot.bus.messages import BusMessageError, Detection, FieldRequest, FirmwareStatus, Frame
from cellbot.bus.zenoh_bus import Bus, BusConfig, SharedMemoryPool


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
        inbox = b.subscribe(FieldRequest)
        pub = router.publisher(FieldRequest)
        deadline = time.monotonic() + 10
        got = None
        while got is None and time.monotonic() < deadline:
            pub.put(FieldRequest(frequency_hz=2.0, heading_rad=0.1, amplitude=0.5, source="t"))
            got = inbox.get(timeout_s=0.1)
        assert got is not None and got.frequency_hz == 2.0 and got.seq >= 1 and got.t_ns > 0


def test_two_nodes_hear_each_other_through_the_router(config):
    with Bus(config, "router", as_router=True), Bus(config, "a") as a, Bus(config, "b") as b:
        inbox = b.subscribe(FieldRequest)
        pub = a.publisher(FieldRequest)
        deadline = time.monotonic() + 10
        got = None
        while got is None and time.monotonic() < deadline:
            pub.put(FieldRequest(frequency_hz=1.0))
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


def test_frame_wire_format_is_header_then_pixels():
    """Version 1 of docs/bus.md: `<4sHqQIIII` (magic, version, t_ns, seq, width, height, roi_x, roi_y), then rows."""
    pix = np.arange(24, dtype=np.uint8).reshape(4, 6)[:, ::2]  # a strided view is sent as its rows
    payload = Frame(7, 3, pix, roi_x=11, roi_y=12).encode()
    header = struct.pack("<4sHqQIIII", b"CBFR", 1, 7, 3, 3, 4, 11, 12)
    assert bytes(payload) == header + np.ascontiguousarray(pix).tobytes()


def test_frame_encodes_into_a_buffer_of_its_size_only():
    pix = np.full((3, 4), 9, np.uint8)
    buffer = Frame(1, 1, np.zeros((3, 4), np.uint8)).encode()
    assert Frame(2, 2, pix).encode(into=buffer) is buffer
    np.testing.assert_array_equal(Frame.decode(buffer).pixels, pix)
    other = Frame(3, 3, np.zeros((2, 2), np.uint8)).encode(into=buffer)
    assert other is not buffer and Frame.decode(buffer).t_ns == 2  # the buffer was left alone


@pytest.mark.parametrize("pixels", [np.zeros((3, 4), np.float32), np.zeros((3, 4, 3), np.uint8)])
def test_frame_of_other_than_2d_uint8_pixels_is_refused(pixels):
    with pytest.raises(BusMessageError, match="2-D uint8"):
        Frame(1, 1, pixels).encode()


needs_shm = pytest.mark.skipif(zenoh_bus._shm is None, reason="this zenoh build has no shared memory")


@needs_shm
def test_large_payloads_go_into_shared_memory_and_a_full_pool_falls_back_to_a_copy():
    pool = SharedMemoryPool()
    small = bytearray(SharedMemoryPool.MIN_BYTES - 1)
    assert pool.wrap(small) is small
    large = bytearray(b"x" * SharedMemoryPool.MIN_BYTES)
    held = [pool.wrap(large) for _ in range(SharedMemoryPool.PAYLOADS)]  # receivers still hold these
    assert all(isinstance(b, zenoh_bus._shm.ZShmMut) and bytes(b) == large for b in held)
    spilled = [pool.wrap(large) for _ in range(3)]
    assert any(b is large for b in spilled)  # no room left: sent as a plain copy


@needs_shm
def test_a_full_frame_reaches_another_client_through_the_router_in_shared_memory(config):
    pix = np.random.default_rng(0).integers(0, 256, (512, 640), dtype=np.uint8)
    with Bus(config, "router", as_router=True), Bus(config, "camera") as a, Bus(config, "vision") as b:
        samples = []
        sub = b.session.declare_subscriber(
            b.key(Frame.TOPIC),
            lambda s: samples.append((s.payload.as_shm() is not None, Frame.decode(s.payload.to_bytes()))),
        )
        pub = a.publisher(Frame)
        deadline = time.monotonic() + 10
        while not samples and time.monotonic() < deadline:
            pub.put(Frame(0, 0, pix, roi_x=3, roi_y=4))
            time.sleep(0.1)
        sub.undeclare()
    assert samples, "no frame arrived"
    in_shm, frame = samples[0]
    assert in_shm and (frame.roi_x, frame.roi_y) == (3, 4)
    np.testing.assert_array_equal(frame.pixels, pix)
