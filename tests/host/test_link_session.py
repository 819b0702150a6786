"""The link's pure core against the Python firmware emulator, in simulated time (no port)."""

import math
from dataclasses import replace

import pytest

from cellbot import protocol as p
from cellbot.control.command import FieldCommand
from cellbot.link.command_gate import CommandGate
from cellbot.link.session import (
    Acked,
    BadFrame,
    Connected,
    DriverSession,
    Nacked,
    Refused,
    ReplyLost,
    Resync,
    Telemetry,
)
from cellbot.sim.emulator import FirmwareEmulator


class Wire:
    """Session <-> emulator in lockstep: every step moves time and carries bytes both ways."""

    def __init__(self, session=None, driver=None):
        self.session = session or DriverSession()
        self.driver = driver or FirmwareEmulator()
        self.t_s = 0.0
        self.events = []
        self.driver.write(self.session.open(self.t_s))

    def run(self, seconds: float, dt_s: float = 0.01, deliver: bool = True) -> list:
        start = len(self.events)
        for _ in range(round(seconds / dt_s)):
            self.t_s += dt_s
            self.driver.advance_to(self.t_s)
            reply, events = self.session.receive(self.driver.read(), self.t_s)
            self.events += events
            out, events = self.session.poll(self.t_s)
            self.events += events
            if deliver:
                self.driver.write(reply + out)
        return self.events[start:]

    def send(self, message) -> None:
        self.driver.write(self.session.send(message, self.t_s))


def kinds(events):
    return [type(e) for e in events]


def test_handshake_connects_and_reports_the_driver():
    wire = Wire()
    events = wire.run(0.05)
    assert Connected in kinds(events)
    assert wire.session.connected and wire.session.info.definitions_hash == p.DEFINITIONS_HASH
    assert wire.session.counters.handshakes == 1


def test_nothing_is_sent_before_the_handshake():
    session = DriverSession()
    assert session.send(p.SetRolling(frequency_hz=1.0, heading_rad=0.0, amplitude=1.0), 0.0) == b""
    session.open(0.0)
    assert session.send(p.Stop(), 0.0) == b""  # handshake, no INFO yet


def test_commands_are_acked_and_the_field_applies():
    wire = Wire()
    wire.run(0.05)
    wire.send(p.SetRolling(frequency_hz=2.0, heading_rad=0.5, amplitude=0.8))
    events = wire.run(0.2)
    assert any(isinstance(e, Acked) and isinstance(e.message, p.SetRolling) for e in events)
    assert wire.driver.state == p.State.ACTIVE
    status = [e.status for e in events if isinstance(e, Telemetry)][-1]
    assert status.frequency_hz == pytest.approx(2.0)


def test_a_refused_command_is_reported_with_its_error():
    wire = Wire()
    wire.run(0.05)
    wire.send(
        p.SetRolling(frequency_hz=50.0, heading_rad=0.0, amplitude=1.0)
    )  # above the driver's f_max 20 Hz
    events = wire.run(0.05)
    nacks = [e for e in events if isinstance(e, Nacked)]
    assert nacks and nacks[0].error == p.ErrorCode.OUT_OF_RANGE
    assert wire.driver.state == p.State.IDLE


def test_an_unanswered_command_is_resent_once_then_counted_lost():
    wire = Wire()
    wire.run(0.05)
    wire.session.send(p.Heartbeat(), wire.t_s)  # never delivered
    events = wire.run(0.2, deliver=False)
    assert wire.session.counters.resent == 1
    assert kinds(events).count(ReplyLost) == 1


def test_lost_replies_in_a_row_restart_the_handshake():
    wire = Wire(DriverSession(lost_replies_to_resync=2))
    wire.run(0.05)
    for _ in range(2):
        wire.session.send(p.Heartbeat(), wire.t_s)
        wire.run(0.2, deliver=False)
    assert Resync in kinds(wire.events)
    assert wire.session.state == "handshake"
    assert Connected in kinds(wire.run(0.3))  # the driver answers the new HELLO


def test_a_driver_reset_is_detected_from_its_uptime_and_forces_a_new_handshake():
    wire = Wire()
    wire.run(0.5)
    wire.send(p.SetRolling(frequency_hz=2.0, heading_rad=0.0, amplitude=1.0))
    wire.run(0.3)
    fresh = FirmwareEmulator()  # the board rebooted: uptime starts again at 0
    fresh.advance_to(wire.t_s - 0.2)
    wire.driver = fresh
    events = wire.run(0.3)
    assert Resync in kinds(events)
    resync = next(e for e in events if isinstance(e, Resync))
    assert "uptime went back" in resync.reason
    assert kinds(events).index(Connected) > kinds(events).index(Resync)
    assert wire.driver.state == p.State.IDLE  # the session never resent the old command


def test_info_nobody_asked_for_means_a_restart():
    wire = Wire()
    wire.run(0.05)
    unasked = p.encode(replace(wire.session.info), seq=99)
    _, events = wire.session.receive(unasked, wire.t_s)
    assert Resync in kinds(events) and wire.session.state == "handshake"


@pytest.mark.parametrize(
    "change, words",
    [({"protocol_version": 2}, "protocol version 2"), ({"definitions_hash": 0x1234}, "definitions hash")],
)
def test_an_incompatible_driver_is_refused(change, words):
    session = DriverSession()
    session.open(0.0)
    info = replace(FirmwareEmulator()._info(), **change)
    _, events = session.receive(p.encode(info, seq=0, check=False), 0.01)
    refused = [e for e in events if isinstance(e, Refused)]
    assert refused and words in refused[0].reason and session.state == "refused"
    assert session.send(p.Stop(), 0.02) == b""
    assert session.poll(1.0) == (b"", [])


def test_a_definitions_mismatch_can_be_allowed_explicitly():
    session = DriverSession(allow_definitions_mismatch=True)
    session.open(0.0)
    info = replace(FirmwareEmulator()._info(), definitions_hash=0x1234)
    _, events = session.receive(p.encode(info, seq=0), 0.01)
    assert Connected in kinds(events)


def test_garbage_on_the_line_is_counted_not_fatal():
    wire = Wire()
    wire.run(0.05)
    _, events = wire.session.receive(b"\x00\x05\x01\x02\x03\x04\x00", wire.t_s)
    assert BadFrame in kinds(events) and wire.session.connected


# ---- command gate ----------------------------------------------------------------------------


def offer(gate, now_s, f=2.0, heading=0.5, amplitude=1.0, stop=False):
    return gate.offer(FieldCommand(f, heading, 0.0 if stop else amplitude), now_s)


def test_gate_passes_a_fresh_command_and_stops_a_stale_one():
    gate = CommandGate(stale_s=0.3)
    assert offer(gate, 1.0) == ""
    assert isinstance(gate.decide(1.1).message, p.SetRolling)
    late = gate.decide(1.31)
    assert late.field_off and "stale" in late.reason


@pytest.mark.parametrize(
    "values, words",
    [
        ({"f": math.nan}, "frequency_hz"),
        ({"heading": math.inf}, "heading_rad"),
        ({"amplitude": 1.5}, "amplitude"),
        ({"f": -1.0}, "frequency_hz"),
        ({"f": 30.0}, "driver's f_max_hz"),
    ],
)
def test_gate_refuses_bad_values_and_holds_the_field_off(values, words):
    gate = CommandGate()
    gate.set_driver_limits(f_max_hz=20.0, amplitude_max=1.0)
    offer(gate, 0.0)
    problem = offer(gate, 0.1, **values)
    assert words in problem
    decision = gate.decide(0.11)
    assert decision.field_off and "refused" in decision.reason and gate.refused == 1


def test_gate_obeys_the_supervisor_until_it_clears():
    gate = CommandGate()
    gate.supervisor_stop("vision lost")
    offer(gate, 0.0)
    assert gate.decide(0.01).field_off and "vision lost" in gate.decide(0.01).reason
    gate.supervisor_clear()
    assert not gate.decide(0.02).field_off


def test_gate_never_replays_a_command_from_before_a_handshake():
    gate = CommandGate()
    offer(gate, 0.0)
    gate.forget(0.05)
    assert gate.decide(0.06).field_off
    offer(gate, 0.07)
    assert not gate.decide(0.08).field_off


def test_gate_stop_command_is_field_off():
    gate = CommandGate()
    offer(gate, 0.0)
    offer(gate, 0.1, stop=True)
    assert gate.decide(0.11).field_off


class NotADriver:
    """What a wrong port does with the host's bytes: echoes them, answers garbage, or nothing."""

    def __init__(self, kind: str):
        self.kind, self._out = kind, b""

    def advance_to(self, t_s: float) -> None:
        pass

    def write(self, data: bytes) -> None:
        if self.kind == "echo":
            self._out += data
        elif self.kind == "garbage" and data:
            self._out += b"\x13\x37 AT+OK\r\n\x00\xff\xfe\x00"

    def read(self) -> bytes:
        out, self._out = self._out, b""
        return out


@pytest.mark.parametrize(
    "kind, says",
    [
        ("echo", "sends our own frames back"),
        ("garbage", "bytes that are not cellbot frames"),
        ("silent", "the port is silent"),
    ],
)
def test_a_port_that_is_not_a_driver_is_named_for_what_it_does(kind, says):
    wire = Wire(driver=NotADriver(kind))
    wire.run(1.0)
    assert wire.session.state == "handshake" and wire.session.handshake_problem(wire.t_s) == ""  # too early
    wire.run(1.5)
    problem = wire.session.handshake_problem(wire.t_s)
    assert problem.startswith("no INFO reply to HELLO for ") and says in problem


def test_a_driver_has_no_handshake_problem():
    wire = Wire()
    wire.run(3.0)
    assert wire.session.connected and wire.session.handshake_problem(wire.t_s) == ""
