"""`cellbot rig check`: the conformance suite for any coil driver that claims to speak SPEC.md.

Another lab runs it against its own rig before connecting the host:

    cellbot rig check --port /dev/ttyACM0 [--baud 500000]

It exercises the handshake, every message, a NACK for each kind of bad input,
the state machine and the command watchdog, the reply and telemetry timing and
the limits, and reports pass / fail per SPEC section. The suite is written
against the SPEC's semantics, not against one firmware. It talks to the
driver through a `Link` (bytes in, bytes out, a clock): `SerialLink` for a real
port (wall clock), `BackendLink` for a simulated driver in lockstep (simulated
time, so the timing checks are exact and repeatable).

The suite leaves the driver IDLE with the configuration it found.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Protocol

from cellbot import protocol as p
from cellbot.settings_file import option

REPLY_TIMEOUT_S = 0.05  # SPEC 8: no answer within 50 ms is a lost frame
REPLY_DEADLINE_S = 0.005  # SPEC 8: answers within 5 ms of the request's last delimiter
BOOT_WAIT_S = 3.0  # HELLO is repeated this long while the driver boots
SAVE_DEADLINE_S = 0.5  # EEPROM writes take ~3.3 ms per byte; SAVE_CONFIG gets longer (see SECTIONS)
TELEMETRY_TOLERANCE = 0.10  # SPEC 8: STATUS period within +-10 % on average
BITS_PER_BYTE = 10  # 8N1 on the wire

SECTIONS = {
    "4": "Receiver checks and errors",
    "5": "Driver state machine and watchdog",
    "6": "Messages",
    "7.4": "Coil mapping and limits",
    "8": "Timing",
    "9": "Capability discovery and versioning",
}


class Link(Protocol):
    """Bytes to and from a driver, and the clock the timing checks use."""

    def send(self, data: bytes) -> None: ...

    def receive(self, timeout_s: float) -> bytes:
        """Bytes the driver sent, waiting up to `timeout_s` for the first one."""
        ...

    def now_s(self) -> float: ...

    def byte_time_s(self) -> float:
        """Time one byte takes on the wire (0 when the link has no wire)."""
        ...


class SerialLink:
    """A real serial port (pyserial), timed with the wall clock."""

    def __init__(self, port: str, baud: int = 500_000):
        import serial  # adapter only: the suite itself never needs pyserial

        self._baud = baud
        self._port = serial.Serial(port, baud, timeout=0)
        self._port.reset_input_buffer()

    def send(self, data: bytes) -> None:
        self._port.write(data)
        self._port.flush()

    def receive(self, timeout_s: float) -> bytes:
        deadline = time.monotonic() + timeout_s
        while True:
            waiting = self._port.in_waiting
            if waiting:
                return self._port.read(waiting)
            if time.monotonic() >= deadline:
                return b""
            time.sleep(0.0002)

    def now_s(self) -> float:
        return time.monotonic()

    def byte_time_s(self) -> float:
        return BITS_PER_BYTE / self._baud

    def close(self) -> None:
        self._port.close()


class BackendLink:
    """A lockstep firmware back end (write / read / advance_to / time_s), timed in simulated time.

    `step_s` is the resolution of every time the suite measures.
    """

    def __init__(self, backend, *, step_s: float = 0.00025, baud: int = 500_000):
        self.backend = backend
        self.step_s = step_s
        self._baud = baud

    def send(self, data: bytes) -> None:
        self.backend.write(data)

    def receive(self, timeout_s: float) -> bytes:
        deadline = self.backend.time_s + max(timeout_s, 0.0)
        while True:
            data = self.backend.read()
            if data or self.backend.time_s >= deadline:
                return data
            self.backend.advance_to(min(deadline, self.backend.time_s + self.step_s))

    def now_s(self) -> float:
        return self.backend.time_s

    def byte_time_s(self) -> float:
        return BITS_PER_BYTE / self._baud


@dataclass(frozen=True)
class Check:
    section: str
    name: str
    passed: bool
    detail: str = ""


@dataclass
class Report:
    checks: list[Check] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return bool(self.checks) and all(c.passed for c in self.checks)

    def sections(self) -> dict[str, list[Check]]:
        out: dict[str, list[Check]] = {}
        for c in self.checks:
            out.setdefault(c.section, []).append(c)
        return dict(sorted(out.items(), key=lambda kv: [int(x) for x in kv[0].split(".")]))

    def section_passed(self, section: str) -> bool:
        checks = self.sections().get(section, [])
        return bool(checks) and all(c.passed for c in checks)

    def text(self) -> str:
        lines = []
        for section, checks in self.sections().items():
            ok = all(c.passed for c in checks)
            passed = sum(c.passed for c in checks)
            lines.append(f"SPEC {section} {SECTIONS[section]}: {'PASS' if ok else 'FAIL'} ({passed}/{len(checks)})")
            for c in checks:
                detail = f": {c.detail}" if c.detail else ""
                lines.append(f"  [{'pass' if c.passed else 'FAIL'}] {c.name}{detail}")
        lines.append("conformance: " + ("PASS" if self.passed else "FAIL"))
        return "\n".join(lines)

    def as_json(self) -> str:
        return json.dumps({"passed": self.passed, "checks": [c.__dict__ for c in self.checks]}, indent=2)


class SuiteAbort(Exception):
    """The driver stopped answering; the remaining checks cannot run."""


@dataclass
class _Reply:
    message: p.Message | None
    seq: int | None
    latency_s: float | None


class _Session:
    """Sequence numbers, decoding and timing of one conversation with the driver."""

    def __init__(self, link: Link):
        self.link = link
        self.decoder = p.StreamDecoder()
        self.seq = 0
        self.statuses: list[tuple[float, p.Status]] = []
        self.replies: list[tuple[float, int, p.Message]] = []
        self.driver_seqs: list[int] = []
        self.bad_frames: list[p.ProtocolError] = []

    def pump(self, timeout_s: float) -> None:
        data = self.link.receive(timeout_s)
        now = self.link.now_s()
        for item in self.decoder.feed(data):
            if isinstance(item, p.ProtocolError):
                self.bad_frames.append(item)
                continue
            self.driver_seqs.append(item.seq)
            if isinstance(item.message, p.Status):
                self.statuses.append((now, item.message))
            else:
                self.replies.append((now, item.seq, item.message))

    def send_raw(self, frame: bytes) -> float:
        """Send bytes; returns the time their last byte is on the wire."""
        start = self.link.now_s()
        self.link.send(frame)
        return max(self.link.now_s(), start + len(frame) * self.link.byte_time_s())

    def next_seq(self) -> int:
        self.seq = (self.seq + 1) & 0xFFFF
        return self.seq

    def request_raw(self, frame: bytes, timeout_s: float = REPLY_TIMEOUT_S) -> _Reply:
        """Send a frame and wait for the first non-STATUS reply."""
        self.replies.clear()
        end = self.send_raw(frame)
        deadline = end + timeout_s
        while not self.replies and self.link.now_s() < deadline:
            self.pump(min(0.002, max(1e-6, deadline - self.link.now_s())))
        if not self.replies:
            return _Reply(None, None, None)
        arrived, seq, msg = self.replies[0]
        own_wire_s = (len(p.encode(msg, seq, check=False)) - 1) * self.link.byte_time_s()
        return _Reply(msg, seq, max(0.0, arrived - end - own_wire_s))

    def request(self, msg: p.Message, timeout_s: float = REPLY_TIMEOUT_S) -> tuple[_Reply, int]:
        seq = self.next_seq()
        return self.request_raw(p.encode(msg, seq, check=False), timeout_s), seq

    def wait(self, duration_s: float) -> None:
        end = self.link.now_s() + duration_s
        while self.link.now_s() < end:
            self.pump(min(0.01, max(1e-6, end - self.link.now_s())))

    def status(self, timeout_s: float = 1.5) -> p.Status:
        """The next STATUS the driver sends."""
        count = len(self.statuses)
        end = self.link.now_s() + timeout_s
        while len(self.statuses) == count:
            if self.link.now_s() >= end:
                raise SuiteAbort(f"no STATUS within {timeout_s} s")
            self.pump(0.01)
        return self.statuses[-1][1]


def _raw(msg_id: int, seq: int, payload: bytes, version: int = p.PROTOCOL_VERSION) -> bytes:
    """A frame built by hand (for malformed content the codec would refuse to make)."""
    body = struct.pack("<BBH", version, msg_id, seq) + payload
    from cobs import cobs

    return b"\x00" + cobs.encode(body + struct.pack("<H", p.crc16(body))) + b"\x00"


def _rolling_payload(frequency_hz: float, heading_rad: float, amplitude: float) -> bytes:
    return struct.pack("<fff", frequency_hz, heading_rad, amplitude)


class ConformanceSuite:
    """All checks, in an order that leaves every later check a known state."""

    def __init__(self, link: Link, *, latency_allowance_s: float = 0.0):
        self.session = _Session(link)
        self.allowance_s = latency_allowance_s
        self.report = Report()
        self.latencies: list[tuple[str, float]] = []
        self.info: p.Info | None = None
        self.config: p.SetConfig | None = None

    # ---- helpers ------------------------------------------------------------------

    def check(self, section: str, name: str, passed: bool, detail: str = "") -> bool:
        self.report.checks.append(Check(section, name, bool(passed), detail))
        return bool(passed)

    def _answer(self, msg: p.Message, label: str, timeout_s: float = REPLY_TIMEOUT_S) -> tuple[_Reply, int]:
        reply, seq = self.session.request(msg, timeout_s)
        if reply.message is None:
            raise SuiteAbort(f"no answer to {label} within {timeout_s * 1000:.0f} ms")
        self.latencies.append((label, reply.latency_s))
        return reply, seq

    def _acked(self, reply: _Reply, seq: int, msg_id: int) -> bool:
        m = reply.message
        return isinstance(m, p.Ack) and m.ack_seq == seq and m.ack_msg_id == msg_id

    def _nack(self, section: str, name: str, frame_or_msg, msg_id: int, code: p.ErrorCode) -> None:
        before = self.session.status()
        if isinstance(frame_or_msg, bytes):
            seq = self.session.seq
            reply = self.session.request_raw(frame_or_msg)
        else:
            reply, seq = self.session.request(frame_or_msg)
        m = reply.message
        ok = isinstance(m, p.Nack) and m.error == code and m.ack_seq == seq and m.ack_msg_id == msg_id
        if reply.latency_s is not None:
            self.latencies.append((name, reply.latency_s))
        after = self.session.status()
        unchanged = after.state == before.state and after.frequency_hz == before.frequency_hz
        counted = after.rejected == before.rejected + 1
        self.check(section, name, ok and unchanged and counted,
                   f"reply {m}, rejected +{after.rejected - before.rejected}, state {before.state}->{after.state}")

    def _silent(self, name: str, frame: bytes, counter: str) -> None:
        before = self.session.status()
        reply = self.session.request_raw(frame)
        after = self.session.status()
        grew = getattr(after, counter) - getattr(before, counter)
        self.check("4", name, reply.message is None and grew == 1,
                   f"reply {reply.message}, {counter} +{grew}")

    # ---- the checks, by SPEC section -----------------------------------------------

    def handshake(self) -> None:
        # a board may still be booting (an Arduino resets when its port opens): HELLO until INFO
        end = self.session.link.now_s() + BOOT_WAIT_S
        reply, _ = self.session.request(p.Hello())
        while reply.message is None and self.session.link.now_s() < end:
            reply, _ = self.session.request(p.Hello())
        if reply.latency_s is not None:
            self.latencies.append(("HELLO", reply.latency_s))
        info = reply.message
        if not self.check("9", "HELLO is answered with INFO", isinstance(info, p.Info), f"got {info}"):
            raise SuiteAbort("no INFO: nothing else can be checked")
        self.info = info
        self.check("9", "protocol_version is 1", info.protocol_version == p.PROTOCOL_VERSION,
                   f"{info.protocol_version}")
        self.check("9", "definitions_hash matches this host", info.definitions_hash == p.DEFINITIONS_HASH,
                   f"0x{info.definitions_hash:08X} vs 0x{p.DEFINITIONS_HASH:08X}")
        self.check("9", "coil_count is 6", info.coil_count == 6, f"{info.coil_count}")
        self.check("9", "capabilities name only defined bits", info.capabilities & ~sum(p.Capability) == 0,
                   f"0x{info.capabilities:X}")
        self.check("9", "synthesis_rate_hz is reported", info.synthesis_rate_hz > 0, f"{info.synthesis_rate_hz} Hz")

    def messages(self) -> None:
        s = self.session
        reply, _ = self._answer(p.GetConfig(), "GET_CONFIG")
        config = reply.message
        if not self.check("6", "GET_CONFIG is answered with CONFIG", isinstance(config, p.Config), f"got {config}"):
            raise SuiteAbort("no CONFIG")
        self.config = p.SetConfig(**{f: getattr(config, f) for f in config.__dataclass_fields__})
        self.check("6", "CONFIG agrees with INFO's limits",
                   math.isclose(config.f_max_hz, self.info.f_max_hz)
                   and math.isclose(config.amplitude_max, self.info.amplitude_max)
                   and config.watchdog_timeout_ms == self.info.watchdog_timeout_ms
                   and config.telemetry_period_ms == self.info.telemetry_period_ms)
        try:
            p.validate(self.config)
            valid = self.config.chirality in (-1, 1)
        except p.ProtocolError:
            valid = False
        self.check("6", "CONFIG is a valid configuration", valid, f"{config}")

        reply, seq = self._answer(p.Stop(), "STOP")
        self.check("6", "STOP is ACKed (seq and id echoed)", self._acked(reply, seq, p.Stop.DEF.id), f"{reply.message}")
        reply, seq = self._answer(p.Heartbeat(), "HEARTBEAT")
        self.check("6", "HEARTBEAT is ACKed", self._acked(reply, seq, p.Heartbeat.DEF.id), f"{reply.message}")
        reply, seq = self._answer(self.config, "SET_CONFIG")
        self.check("6", "SET_CONFIG (the current one) is ACKed in IDLE",
                   self._acked(reply, seq, p.SetConfig.DEF.id), f"{reply.message}")

        f = min(2.0, self.config.f_max_hz)
        amplitude = min(0.5, self.config.amplitude_max)
        reply, seq = self._answer(p.SetRolling(frequency_hz=f, heading_rad=0.5, amplitude=amplitude), "SET_ROLLING")
        self.check("6", "SET_ROLLING is ACKed", self._acked(reply, seq, p.SetRolling.DEF.id), f"{reply.message}")
        status = s.status()
        self.check("6", "STATUS shows the applied rolling command",
                   status.state == p.State.ACTIVE and math.isclose(status.frequency_hz, f, rel_tol=1e-6)
                   and math.isclose(status.amplitude, amplitude, rel_tol=1e-6) and status.last_seq == seq,
                   f"{status}")
        reply, seq = self._answer(p.SetStatic(bx=amplitude / 2, by=0.0, bz=-amplitude / 2), "SET_STATIC")
        self.check("6", "SET_STATIC is ACKed", self._acked(reply, seq, p.SetStatic.DEF.id), f"{reply.message}")
        status = s.status()
        self.check("6", "STATUS shows ACTIVE after SET_STATIC", status.state == p.State.ACTIVE, f"{status}")
        reply, seq = self._answer(p.Stop(), "STOP")
        status = s.status()
        self.check("6", "STOP leaves IDLE with the field off",
                   self._acked(reply, seq, p.Stop.DEF.id) and status.state == p.State.IDLE
                   and status.frequency_hz == 0 and status.amplitude == 0, f"{status}")

        persists = bool(self.info.capabilities & p.Capability.CONFIG_PERSIST)
        reply, seq = self._answer(p.SaveConfig(), "SAVE_CONFIG", timeout_s=SAVE_DEADLINE_S)
        m = reply.message
        if persists:
            self.check("6", "SAVE_CONFIG is ACKed (CONFIG_PERSIST)", self._acked(reply, seq, p.SaveConfig.DEF.id),
                       f"{m} after {reply.latency_s * 1000:.1f} ms")
        else:
            self.check("6", "SAVE_CONFIG is NACKed STORAGE_FAILED (no CONFIG_PERSIST)",
                       isinstance(m, p.Nack) and m.error == p.ErrorCode.STORAGE_FAILED, f"{m}")
        self.latencies.pop()  # SAVE_CONFIG has its own deadline (an EEPROM write), not the 5 ms one

        seqs = s.driver_seqs
        steps = {(b - a) & 0xFFFF for a, b in zip(seqs, seqs[1:])}
        self.check("6", "driver seq increases by one per frame", steps <= {1}, f"steps seen {sorted(steps)}")
        self.check("6", "every frame from the driver decodes", not s.bad_frames, f"{s.bad_frames[:3]}")

    def receiver_checks(self) -> None:
        s = self.session
        good = p.encode(p.Heartbeat(), s.next_seq())
        corrupt = bytearray(good)
        corrupt[-3] ^= 0x55
        self._silent("bad CRC: counted in crc_errors, no reply", bytes(corrupt), "crc_errors")
        self._silent("bad COBS: counted in framing_errors, no reply", b"\x00\x05\x01\x02\x03\x00", "framing_errors")
        self._silent("too short: counted in framing_errors, no reply", b"\x00\x04\x01\x13\x01\x00", "framing_errors")
        self._silent("too long: counted in framing_errors, no reply", b"\x00" + bytes(range(1, 101)) + b"\x00",
                     "framing_errors")
        heartbeat = p.Heartbeat.DEF.id
        rolling = p.SetRolling.DEF.id
        self._nack("4", "wrong version: NACK BAD_VERSION", _raw(heartbeat, s.next_seq(), b"", version=2), heartbeat,
                   p.ErrorCode.BAD_VERSION)
        self._nack("4", "undefined id: NACK UNKNOWN_MESSAGE", _raw(0x7F, s.next_seq(), b""), 0x7F,
                   p.ErrorCode.UNKNOWN_MESSAGE)
        self._nack("4", "driver-to-host id: NACK UNKNOWN_MESSAGE",
                   _raw(p.Ack.DEF.id, s.next_seq(), struct.pack("<HB", 1, 2)), p.Ack.DEF.id,
                   p.ErrorCode.UNKNOWN_MESSAGE)
        self._nack("4", "wrong payload length: NACK BAD_LENGTH", _raw(rolling, s.next_seq(), b"\x00" * 8), rolling,
                   p.ErrorCode.BAD_LENGTH)
        self._nack("4", "NaN: NACK NOT_FINITE", _raw(rolling, s.next_seq(), _rolling_payload(math.nan, 0.0, 0.5)),
                   rolling, p.ErrorCode.NOT_FINITE)
        self._nack("4", "infinity: NACK NOT_FINITE",
                   _raw(rolling, s.next_seq(), _rolling_payload(1.0, math.inf, 0.5)), rolling,
                   p.ErrorCode.NOT_FINITE)
        self._nack("4", "field beyond messages.toml limits: NACK OUT_OF_RANGE",
                   _raw(rolling, s.next_seq(), _rolling_payload(1.0, 0.0, 1.5)), rolling,
                   p.ErrorCode.OUT_OF_RANGE)
        reply, _ = self._answer(p.Hello(), "HELLO after bad input")
        self.check("4", "driver still answers after bad input", isinstance(reply.message, p.Info))

    def state_machine(self) -> None:
        s, config = self.session, self.config
        f = min(2.0, config.f_max_hz)
        reply, _ = self._answer(p.SetRolling(frequency_hz=f, heading_rad=0.0, amplitude=min(0.5, config.amplitude_max)),
                                "SET_ROLLING")
        self._nack("5", "SET_CONFIG while ACTIVE: NACK BAD_STATE", config, p.SetConfig.DEF.id, p.ErrorCode.BAD_STATE)
        reply, _ = self._answer(p.Stop(), "STOP")
        self._nack("5", "chirality 0: NACK OUT_OF_RANGE", replace(config, chirality=0), p.SetConfig.DEF.id,
                   p.ErrorCode.OUT_OF_RANGE)

        # watchdog: keep the field on with HEARTBEATs well past the timeout, then go quiet
        timeout_s = config.watchdog_timeout_ms / 1000
        reply, _ = self._answer(p.SetRolling(frequency_hz=f, heading_rad=0.0, amplitude=min(0.5, config.amplitude_max)),
                                "SET_ROLLING")
        before = s.status()
        for _ in range(4):
            s.wait(timeout_s / 3)
            self._answer(p.Heartbeat(), "HEARTBEAT")
        last_feed = s.link.now_s()
        held = s.status()
        self.check("5", "HEARTBEAT every timeout/3 keeps the field on", held.state == p.State.ACTIVE, f"{held}")
        period_s = config.telemetry_period_ms / 1000
        tripped_at = None
        end = last_feed + timeout_s + 3 * period_s + 0.1
        while s.link.now_s() < end:
            status = s.status()
            if status.state != p.State.ACTIVE:
                tripped_at = s.statuses[-1][0]
                break
        after = s.statuses[-1][1]
        self.check("5", "silence trips the watchdog: FAULT, fault WATCHDOG, watchdog_trips +1",
                   after.state == p.State.FAULT and after.fault == p.Fault.WATCHDOG
                   and after.watchdog_trips == before.watchdog_trips + 1 and after.frequency_hz == 0, f"{after}")
        if tripped_at is not None:
            seen_s = tripped_at - last_feed
            # STATUS reports the trip at the first telemetry instant after it (plus its own transmission)
            self.check("5", "the trip comes after the timeout, reported within one telemetry period",
                       timeout_s - period_s <= seen_s <= timeout_s + period_s + 0.005 + self.allowance_s,
                       f"first FAULT STATUS {seen_s * 1000:.1f} ms after the last feed (timeout {timeout_s * 1000:.0f})")
        reply, seq = self._answer(p.SetRolling(frequency_hz=f, heading_rad=1.0, amplitude=min(0.5, config.amplitude_max)),
                                  "SET_ROLLING from FAULT")
        status = s.status()
        self.check("5", "SET_ROLLING leaves FAULT for ACTIVE, fault cleared",
                   self._acked(reply, seq, p.SetRolling.DEF.id) and status.state == p.State.ACTIVE
                   and status.fault == p.Fault.NONE, f"{status}")
        reply, _ = self._answer(p.Stop(), "STOP")
        status = s.status()
        self.check("5", "STOP returns to IDLE", status.state == p.State.IDLE, f"{status}")

    def limits(self) -> None:
        config = self.config
        f_max = config.f_max_hz
        reply, seq = self._answer(p.SetRolling(frequency_hz=f_max, heading_rad=0.0, amplitude=0.1), "SET_ROLLING")
        self.check("7.4", "SET_ROLLING at f_max is accepted", self._acked(reply, seq, p.SetRolling.DEF.id),
                   f"{reply.message}")
        self._answer(p.Stop(), "STOP")
        if f_max < 100.0:
            self._nack("7.4", "SET_ROLLING above the configured f_max: NACK OUT_OF_RANGE",
                       p.SetRolling(frequency_hz=min(100.0, f_max + 1.0), heading_rad=0.0, amplitude=0.1),
                       p.SetRolling.DEF.id, p.ErrorCode.OUT_OF_RANGE)
        lowered = replace(config, amplitude_max=min(0.5, config.amplitude_max))
        reply, seq = self._answer(lowered, "SET_CONFIG")
        if self.check("7.4", "SET_CONFIG lowering amplitude_max is ACKed", self._acked(reply, seq, p.SetConfig.DEF.id)):
            limit = lowered.amplitude_max
            self._nack("7.4", "amplitude above amplitude_max: NACK OUT_OF_RANGE",
                       p.SetRolling(frequency_hz=1.0, heading_rad=0.0, amplitude=min(1.0, limit + 0.25)),
                       p.SetRolling.DEF.id, p.ErrorCode.OUT_OF_RANGE)
            self._nack("7.4", "static component above amplitude_max: NACK OUT_OF_RANGE",
                       p.SetStatic(bx=0.0, by=0.0, bz=-min(1.0, limit + 0.25)), p.SetStatic.DEF.id,
                       p.ErrorCode.OUT_OF_RANGE)
            reply, _ = self._answer(p.GetConfig(), "GET_CONFIG")
            self.check("7.4", "the new limit is in force at once",
                       isinstance(reply.message, p.Config) and math.isclose(reply.message.amplitude_max, limit))
        reply, seq = self._answer(config, "SET_CONFIG (restore)")
        self.check("7.4", "the original configuration is restored", self._acked(reply, seq, p.SetConfig.DEF.id))

    def timing(self) -> None:
        s = self.session
        deadline = REPLY_DEADLINE_S + self.allowance_s
        worst_label, worst = max(self.latencies, key=lambda kv: kv[1])
        self.check("8", f"every answer within {deadline * 1000:.1f} ms", worst <= deadline,
                   f"worst {worst * 1000:.2f} ms ({worst_label}) over {len(self.latencies)} answers")
        period_s = self.config.telemetry_period_ms / 1000
        s.statuses.clear()
        s.wait(10 * period_s + period_s / 2)
        times = [t for t, _ in s.statuses]
        if len(times) >= 3:
            mean_s = (times[-1] - times[0]) / (len(times) - 1)
            self.check("8", "STATUS every telemetry_period_ms (+-10 % on average)",
                       abs(mean_s - period_s) <= TELEMETRY_TOLERANCE * period_s,
                       f"mean {mean_s * 1000:.1f} ms over {len(times)} STATUS, configured {period_s * 1000:.0f} ms")
        else:
            self.check("8", "STATUS every telemetry_period_ms (+-10 % on average)", False,
                       f"{len(times)} STATUS in {11 * period_s:.1f} s")
        uptimes = [m.uptime_ms for _, m in s.statuses]
        self.check("8", "STATUS uptime_ms increases", all(b > a for a, b in zip(uptimes, uptimes[1:])), f"{uptimes}")

    def run(self) -> Report:
        steps: list[Callable[[], None]] = [self.handshake, self.messages, self.receiver_checks, self.state_machine,
                                           self.limits, self.timing]  # fmt: skip
        for step in steps:
            try:
                step()
            except SuiteAbort as exc:
                self.check("9" if step == self.handshake else "8", f"driver keeps answering ({step.__name__})",
                           False, str(exc))
                break
        self.session.request(p.Stop())
        return self.report


def run_suite(link: Link, *, latency_allowance_s: float = 0.0) -> Report:
    return ConformanceSuite(link, latency_allowance_s=latency_allowance_s).run()


# ---- CLI --------------------------------------------------------------------------------


def register(sub) -> None:
    rig = sub.add_parser("rig", help="tools for a coil-driver rig")
    rig_sub = rig.add_subparsers(dest="rig_command", required=True, metavar="RIG_COMMAND")
    check = rig_sub.add_parser("check", help="run the SPEC conformance suite against a coil driver")
    check.add_argument("--port", required=True, help="serial port of the driver, e.g. /dev/ttyACM0")
    check.add_argument("--baud", type=option(int, minimum=1), default=500_000, help="baud rate (SPEC: 500000)")
    check.add_argument("--allowance-ms", type=option(float, minimum=0.0, maximum=1000.0), default=2.0,
                       help="extra latency the host side adds (USB, OS) on top of the SPEC's 5 ms (default 2)")
    check.add_argument("--json", action="store_true", help="print the report as JSON")
    check.set_defaults(func=run_check)


def run_check(args: argparse.Namespace) -> int:
    from cellbot.errors import UserError

    if args.baud <= 0:
        raise UserError(f"--baud is {args.baud}; give the driver's baud rate (SPEC: 500000)")
    if args.allowance_ms < 0:
        raise UserError(f"--allowance-ms is {args.allowance_ms}; give 0 or more milliseconds")
    try:
        link = SerialLink(args.port, args.baud)
    except Exception as exc:  # pyserial raises SerialException / OSError / ValueError
        raise UserError(f"cannot open {args.port} ({exc}); check the port name and that no other program holds it")
    try:
        report = run_suite(link, latency_allowance_s=args.allowance_ms / 1000)
    finally:
        link.close()
    print(report.as_json() if args.json else report.text())
    return 0 if report.passed else 1
