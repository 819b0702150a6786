"""The simulated rig: lockstep composition of firmware, physics and camera; the real-time pty runner."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest
import serial

from cellbot import protocol as p
from cellbot.sim import scenario
from cellbot.sim.emulator import FirmwareEmulator
from cellbot.sim.pty_port import PtyPort
from cellbot.sim.rig import BackendUnavailable, RealTimeRunner, SimulatedRig, make_backend

ROLL = p.SetRolling(frequency_hz=5.0, heading_rad=0.0, amplitude=1.0)


class RecordingPhysics:
    """Stand-in physics: remembers every advance call; moves 1 um per call."""

    def __init__(self):
        self.calls = []
        self.position_um = np.zeros(2)

    def advance(self, t_end_s, t_s, duties):
        self.calls.append((t_end_s, np.array(t_s), np.array(duties)))
        self.position_um = self.position_um + 1.0


class TinyRenderer:
    """Stand-in camera: an 8 x 8 frame whose first pixel encodes the x position; `fail` makes it raise."""

    def __init__(self, fail: bool = False):
        self.fail = fail
        self.positions = []

    def render(self, position_um, roi=None):
        if self.fail:
            raise RuntimeError("camera broke")
        self.positions.append(np.array(position_um))
        frame = np.zeros((8, 8), np.uint8)
        frame[0, 0] = int(position_um[0]) % 256
        return frame


def decoded(data: bytes) -> list[p.Message]:
    return [item.message for item in p.StreamDecoder().feed(data)]


# ---- lockstep ---------------------------------------------------------------------


def test_step_feeds_the_physics_exactly_the_duties_the_firmware_produced():
    physics = RecordingPhysics()
    reference = FirmwareEmulator()
    rig = SimulatedRig(FirmwareEmulator(), physics, TinyRenderer())
    for target in (rig, reference):
        target.write(p.encode(ROLL, 1))
    rig.step(0.05)
    rig.step(0.07)
    t_ref, d_ref = reference.advance_to(0.05)
    (t_end1, t1, d1), (t_end2, t2, d2) = physics.calls
    assert (t_end1, t_end2) == (0.05, pytest.approx(0.12))
    np.testing.assert_array_equal(t1, t_ref)
    np.testing.assert_array_equal(d1, d_ref)
    assert t2[0] == t1[-1] and len(t2) == round(0.07 * reference.rate_hz) + 1
    assert rig.time_s == pytest.approx(0.12)
    assert [type(m) for m in decoded(rig.read())] == [p.Ack, p.Status]


def test_frame_renders_at_the_current_physics_position():
    renderer = TinyRenderer()
    rig = SimulatedRig(FirmwareEmulator(), RecordingPhysics(), renderer)
    rig.step(0.01)
    rig.step(0.01)
    frame = rig.frame()
    assert frame[0, 0] == 2 and renderer.positions[-1].tolist() == [2.0, 2.0]


def test_step_refuses_to_go_backwards():
    rig = SimulatedRig(FirmwareEmulator(), RecordingPhysics(), TinyRenderer())
    with pytest.raises(ValueError, match="dt_s is -0.1; a step moves simulated time forward"):
        rig.step(-0.1)


def test_from_scenario_rolls_the_cellbot_while_commanded_and_the_watchdog_stops_it():
    world = scenario.load_default()
    with SimulatedRig.from_scenario(world, seed=3) as rig:
        assert rig.backend.rate_hz == world.rig.field_update_hz
        start = rig.position_um.copy()
        rig.write(p.encode(ROLL, 1))
        for k in range(10):  # 1 s of rolling at 5 Hz, heartbeats every 0.1 s
            rig.step(0.1)
            rig.write(p.encode(p.Heartbeat(), 2 + k))
        rolled = np.linalg.norm(rig.position_um - start)
        assert rolled > 0.5 * 5 * world.physics.rolling_um_per_cycle  # at least half the nominal 5 cycles
        rig.step(0.6)  # no heartbeat: watchdog trips 0.5 s after the last one, the field is off
        stopped_at = rig.position_um.copy()
        rig.step(2.0)
        drift = np.linalg.norm(rig.position_um - stopped_at)
        assert drift < 0.2 * rolled  # only Brownian motion and drift remain
        assert decoded(rig.read())[-1].fault == p.Fault.WATCHDOG
        frame = rig.frame(roi=(0, 0, 64, 48))
        assert frame is None or (frame.shape == (48, 64) and frame.dtype == np.uint8)


def test_backends_by_name_with_clear_errors(tmp_path):
    assert isinstance(make_backend("python", rate_hz=8000), FirmwareEmulator)
    with pytest.raises(ValueError, match="firmware is 'arm'; choose one of python, avr"):
        make_backend("arm")
    with pytest.raises(
        BackendUnavailable, match=r"missing\.elf is missing; build it with `make firmware harness`"
    ):
        make_backend("avr", elf_path=tmp_path / "missing.elf")


# ---- real time on a pty --------------------------------------------------------------


def _read_until(port: serial.Serial, wanted: type, limit: int = 200) -> list[p.Message]:
    """Read (bounded: `limit` reads of at most the port timeout) until a `wanted` message arrives."""
    decoder, got = p.StreamDecoder(), []
    for _ in range(limit):
        got += [i.message for i in decoder.feed(port.read(port.in_waiting or 1)) if isinstance(i, p.Packet)]
        if any(isinstance(m, wanted) for m in got):
            return got
    raise AssertionError(f"no {wanted.__name__} from the simulated driver; got {got}")


def test_runner_serves_the_firmware_on_a_pty_that_pyserial_opens_and_publishes_frames():
    frames, got_frame = [], threading.Event()

    def on_frame(frame, t_ns):
        frames.append((frame, t_ns))
        got_frame.set()

    rig = SimulatedRig(FirmwareEmulator(), RecordingPhysics(), TinyRenderer())
    with RealTimeRunner(rig, frame_period_s=0.02, on_frame=on_frame) as runner:
        with serial.Serial(runner.path, 500000, timeout=0.05) as port:
            port.write(p.encode(p.Hello(), 1))
            assert any(isinstance(m, p.Info) for m in _read_until(port, p.Info))
            port.write(p.encode(p.SetStatic(bx=0.0, by=0.0, bz=0.5), 2))
            assert p.Ack(ack_seq=2, ack_msg_id=p.SetStatic.DEF.id) in _read_until(port, p.Ack)
            assert isinstance(_read_until(port, p.Status)[-1], p.Status)  # telemetry paced by the wall clock
        with serial.Serial(runner.path, 500000, timeout=0.05) as port:  # a host that reopens the port
            port.write(p.encode(p.Hello(), 3))
            assert any(isinstance(m, p.Info) for m in _read_until(port, p.Info))
        assert got_frame.wait(10.0)
    assert not runner.running
    frame, t_ns = frames[0]
    assert frame.shape == (8, 8) and isinstance(t_ns, int)
    assert rig.time_s > 0


def test_runner_close_raises_what_broke_its_threads():
    rig = SimulatedRig(FirmwareEmulator(), RecordingPhysics(), TinyRenderer(fail=True))
    runner = RealTimeRunner(rig, frame_period_s=0.01, on_frame=lambda frame, t_ns: None).start()
    assert runner.wait(10.0)  # the camera thread failed and stopped the runner
    with pytest.raises(RuntimeError, match="camera broke"):
        runner.close()


def test_runner_refuses_nonpositive_periods():
    rig = SimulatedRig(FirmwareEmulator(), RecordingPhysics(), TinyRenderer())
    with pytest.raises(ValueError, match="must be > 0"):
        RealTimeRunner(rig, frame_period_s=0.0)


def test_pty_port_drops_whole_frames_when_the_host_does_not_read():
    frame = p.encode(p.Heartbeat(), 1) * 5  # 45 bytes: stands for any whole send
    with PtyPort(max_pending_bytes=200) as port:
        for _ in range(10_000):  # far more than the kernel buffers
            port.send(frame)
        assert port.dropped_bytes > 0 and port.dropped_bytes % len(frame) == 0
        host = os.open(port.path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
        received = bytearray()
        try:
            for _ in range(10_000):  # bounded: read and flush until both sides are empty
                try:
                    chunk = os.read(host, 65536)
                except BlockingIOError:
                    chunk = b""
                received += chunk
                port.send(b"")
                if not chunk and not port.pending_bytes:
                    break
        finally:
            os.close(host)
    assert len(received) % len(frame) == 0 and received == frame * (len(received) // len(frame))
    assert len(received) + port.dropped_bytes == 10_000 * len(frame)
