"""`cellbot rig check`: the conformance suite for any coil driver that claims to speak SPEC.md.

Another lab runs it against its own rig before connecting the host:

    cellbot rig check --port /dev/ttyACM0 [--baud 500000]

It exercises the handshake, every message, a NACK for each kind of bad input,
the state machine and the command watchdog, field synthesis through
FIELD_SAMPLE (section 7; a driver without it is reported "not verified", never
fully conforming), the reply and telemetry timing and the limits, and reports
every check as pass, fail, not applicable (with the reason) or not verified,
per SPEC section. Throughout, except while it lets the watchdog trip, it sends
HEARTBEAT every quarter of the driver's watchdog timeout (the SPEC asks for at
least every third), so any allowed configuration can be checked. Timing is
judged on percentiles over at least 200 answers against a stated host
allowance, with the machine's load in the report. The suite is written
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
import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Protocol, TypeVar, cast

import numpy as np

from cellbot import protocol as p
from cellbot.protocol import synthesis
from cellbot.settings_file import option

M = TypeVar("M", bound=p.Message)

REPLY_TIMEOUT_S = 0.05  # SPEC 8: no answer within 50 ms is a lost frame
REPLY_DEADLINE_S = 0.005  # SPEC 8: answers within 5 ms of the request's last delimiter
BOOT_WAIT_S = 3.0  # HELLO is repeated this long while the driver boots
SAVE_DEADLINE_S = 0.5  # EEPROM writes take ~3.3 ms per byte; SAVE_CONFIG gets longer (see SECTIONS)
TELEMETRY_TOLERANCE = 0.10  # SPEC 8: STATUS period within +-10 % on average
STATUS_JITTER_MS = 10  # SPEC 8: each STATUS within 10 ms of its due time
BITS_PER_BYTE = 10  # 8N1 on the wire
TIMING_ANSWERS = 200  # SPEC 11: reply timing is judged on percentiles over at least this many answers
TIMING_PERCENTILE = 99  # ... this one against the 5 ms deadline plus the host allowance
KEEPALIVE_FRACTION = 0.25  # HEARTBEAT every quarter of the watchdog timeout (SPEC 5: at least every third)
TICK_RATE_TOLERANCE = 0.01  # SPEC 7.5: ticks counted against the host clock, within 1 %
WATCHDOG_TICK_SLACK = (2, 1)  # SPEC 7.5: trip tick - feed tick within [T - 2, T + 1] ticks
PASS, FAIL, NOT_APPLICABLE, NOT_VERIFIED = "pass", "fail", "not applicable", "not verified"

SPEC_VERSION = "1.1.1"

SECTIONS = {
    "4": "Receiver checks and errors",
    "5": "Driver state machine and watchdog",
    "6": "Messages",
    "7": "Field synthesis (FIELD_SAMPLE)",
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

    `step_s` is the resolution of the times the suite measures within `reply_window_s` of a send
    (answers); `idle_step_s` that of the rest (STATUS, waits), where 5 ms is plenty (each step of a
    simulated board is a round trip to its process).
    """

    def __init__(
        self,
        backend,
        *,
        step_s: float = 0.0005,
        idle_step_s: float = 0.005,
        reply_window_s: float = REPLY_DEADLINE_S + 0.001,
        baud: int = 500_000,
    ):
        self.backend = backend
        self.step_s = step_s
        self.idle_step_s = idle_step_s
        self.reply_window_s = reply_window_s
        self._baud = baud
        self._sent_s = -math.inf

    def send(self, data: bytes) -> None:
        self.backend.write(data)
        self._sent_s = self.backend.time_s

    def receive(self, timeout_s: float) -> bytes:
        deadline = self.backend.time_s + max(timeout_s, 0.0)
        while True:
            data = self.backend.read()
            now = self.backend.time_s
            if data or now >= deadline:
                return data
            step = self.step_s if now - self._sent_s < self.reply_window_s else self.idle_step_s
            self.backend.advance_to(min(deadline, now + step))

    def now_s(self) -> float:
        return self.backend.time_s

    def byte_time_s(self) -> float:
        return BITS_PER_BYTE / self._baud


@dataclass(frozen=True)
class Check:
    """One check's outcome: pass, fail, not applicable (this driver's config makes it moot; detail
    says why) or not verified (the driver lacks the capability that makes it observable)."""

    section: str
    name: str
    outcome: str
    detail: str = ""

    @property
    def passed(self) -> bool:
        return self.outcome in (PASS, NOT_APPLICABLE)


@dataclass
class Report:
    checks: list[Check] = field(default_factory=list)
    host: dict = field(default_factory=dict)  # the machine the suite ran on (load), for the timing checks

    @property
    def passed(self) -> bool:
        """Fully conforming: nothing failed and nothing left unverified."""
        return bool(self.checks) and all(c.passed for c in self.checks)

    def sections(self) -> dict[str, list[Check]]:
        out: dict[str, list[Check]] = {}
        for c in self.checks:
            out.setdefault(c.section, []).append(c)
        return dict(sorted(out.items(), key=lambda kv: [int(x) for x in kv[0].split(".")]))

    def section_passed(self, section: str) -> bool:
        checks = self.sections().get(section, [])
        return bool(checks) and all(c.passed for c in checks)

    def verdict(self) -> str:
        outcomes = {c.outcome for c in self.checks}
        if FAIL in outcomes or not self.checks:
            return "FAIL"
        return "NOT FULLY VERIFIED" if NOT_VERIFIED in outcomes else "PASS"

    def text(self) -> str:
        lines = []
        for section, checks in self.sections().items():
            outcomes = {c.outcome for c in checks}
            state = "FAIL" if FAIL in outcomes else "NOT VERIFIED" if outcomes == {NOT_VERIFIED} else "PASS"
            counts = ", ".join(
                f"{sum(c.outcome == o for c in checks)} {o}"
                for o in (PASS, FAIL, NOT_APPLICABLE, NOT_VERIFIED)
                if o in outcomes
            )
            lines.append(f"SPEC {section} {SECTIONS[section]}: {state} ({counts})")
            for c in checks:
                detail = f": {c.detail}" if c.detail else ""
                lines.append(f"  [{c.outcome if c.outcome != FAIL else 'FAIL'}] {c.name}{detail}")
        if self.host:
            lines.append("host: " + ", ".join(f"{k} {v}" for k, v in self.host.items()))
        lines.append("conformance: " + self.verdict())
        return "\n".join(lines)

    def as_json(self) -> str:
        """SPEC 11's JSON report (format "cellbot-rig-check", version 1)."""
        return json.dumps(
            {
                "format": "cellbot-rig-check",
                "version": 1,
                "spec": SPEC_VERSION,
                "verdict": self.verdict(),
                "passed": self.passed,
                "host": self.host,
                "checks": [{**c.__dict__, "passed": c.passed} for c in self.checks],
            },
            indent=2,
        )


class SuiteAbort(Exception):
    """The driver stopped answering; the remaining checks cannot run."""


@dataclass
class _Reply:
    message: p.Message | None
    seq: int | None
    latency_s: float | None


class _Session:
    """Sequence numbers, decoding, timing and the keep-alive of one conversation with the driver.

    With `keepalive_s` set, every pump sends a HEARTBEAT once that long has passed since the last
    frame the driver accepted, so waiting for a STATUS never trips the watchdog; keep-alive ACKs
    never count as the answer to a request, and their answer times join `latencies`.
    """

    def __init__(self, link: Link, *, allowance_s: float = 0.0):
        self.link = link
        self.allowance_s = allowance_s  # the host's allowance stretches every wait for an answer
        self.decoder = p.StreamDecoder()
        self.seq = 0
        self.statuses: list[tuple[float, p.Status]] = []
        self.replies: list[tuple[float, int, p.Message]] = []
        self.driver_seqs: list[int] = []
        self.bad_frames: list[p.ProtocolError] = []
        self.latencies: list[tuple[str, float]] = []
        self.keepalive_s: float | None = None
        self.last_accepted_seq: int | None = None
        self._last_feed_s = link.now_s()
        self._keepalive_sent: dict[int, float] = {}

    def pump(self, timeout_s: float) -> None:
        self._keep_alive()
        data = self.link.receive(timeout_s)
        now = self.link.now_s()
        for item in self.decoder.feed(data):
            if isinstance(item, p.ProtocolError):
                self.bad_frames.append(item)
                continue
            self.driver_seqs.append(item.seq)
            msg = item.message
            if isinstance(msg, p.Status):
                self.statuses.append((now, msg))
            elif isinstance(msg, p.Ack) and msg.ack_seq in self._keepalive_sent:
                sent = self._keepalive_sent.pop(msg.ack_seq)
                self.latencies.append(("HEARTBEAT (keep-alive)", self._latency(sent, now, msg, item.seq)))
                self._fed(now, msg.ack_seq)
            else:
                self.replies.append((now, item.seq, msg))

    def _keep_alive(self) -> None:
        if self.keepalive_s is None or self.link.now_s() - self._last_feed_s < self.keepalive_s:
            return
        seq = self.next_seq()
        self._keepalive_sent[seq] = self.send_raw(p.encode(p.Heartbeat(), seq))
        self._last_feed_s = self.link.now_s()  # once per period, answered or not

    def _fed(self, now: float, seq: int) -> None:
        self._last_feed_s = now
        self.last_accepted_seq = seq

    def _latency(self, end: float, arrived: float, msg: p.Message, seq: int) -> float:
        own_wire_s = (len(p.encode(msg, seq, check=False)) - 1) * self.link.byte_time_s()
        return max(0.0, arrived - end - own_wire_s)

    def send_raw(self, frame: bytes) -> float:
        """Send bytes; returns the time their last byte is on the wire."""
        start = self.link.now_s()
        self.link.send(frame)
        return max(self.link.now_s(), start + len(frame) * self.link.byte_time_s())

    def next_seq(self) -> int:
        self.seq = (self.seq + 1) & 0xFFFF
        return self.seq

    def request_raw(self, frame: bytes, seq: int | None, timeout_s: float = REPLY_TIMEOUT_S) -> _Reply:
        """Send a frame and wait for its answer: ACK / NACK echoing `seq` (None: any), or another reply."""
        self.replies.clear()
        end = self.send_raw(frame)
        deadline = end + timeout_s + self.allowance_s

        def answer():
            for arrived, driver_seq, msg in self.replies:
                if seq is None or not isinstance(msg, (p.Ack, p.Nack)) or msg.ack_seq == seq:
                    return arrived, driver_seq, msg
            return None

        while answer() is None and self.link.now_s() < deadline:
            self.pump(min(0.002, max(1e-6, deadline - self.link.now_s())))
        found = answer()
        if found is None:
            return _Reply(None, None, None)
        arrived, driver_seq, msg = found
        if not isinstance(msg, p.Nack) and seq is not None:
            self._fed(arrived, seq)
        return _Reply(msg, driver_seq, self._latency(end, arrived, msg, driver_seq))

    def request(self, msg: p.Message, timeout_s: float = REPLY_TIMEOUT_S) -> tuple[_Reply, int]:
        seq = self.next_seq()
        return self.request_raw(p.encode(msg, seq, check=False), seq, timeout_s), seq

    def wait(self, duration_s: float) -> None:
        end = self.link.now_s() + duration_s
        while self.link.now_s() < end:
            self.pump(min(0.005, max(1e-6, end - self.link.now_s())))

    def status(self, timeout_s: float = 1.5) -> p.Status:
        """The next STATUS the driver sends."""
        count = len(self.statuses)
        end = self.link.now_s() + timeout_s
        while len(self.statuses) == count:
            if self.link.now_s() >= end:
                raise SuiteAbort(f"no STATUS within {timeout_s} s")
            self.pump(0.005)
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
        self.session = _Session(link, allowance_s=latency_allowance_s)
        self.allowance_s = latency_allowance_s
        self.lost: list[str] = []  # requests whose answer did not come within 50 ms (plus the allowance)
        self.report = Report(host=_host_figures())
        self.info: p.Info  # set by handshake()
        self.config: p.SetConfig  # the driver's own configuration, set by messages()

    @property
    def latencies(self) -> list[tuple[str, float]]:
        return self.session.latencies

    # ---- helpers ------------------------------------------------------------------

    def check(self, section: str, name: str, passed: bool, detail: str = "") -> bool:
        self.report.checks.append(Check(section, name, PASS if passed else FAIL, detail))
        return bool(passed)

    def expect(self, section: str, name: str, message: p.Message | None, kind: type[M], abort: str) -> M:
        """Check that an answer is a `kind` and return it; without it the suite stops (SuiteAbort)."""
        self.check(section, name, isinstance(message, kind), f"got {message}")
        if not isinstance(message, kind):
            raise SuiteAbort(abort)
        return message

    def not_applicable(self, section: str, name: str, reason: str) -> None:
        self.report.checks.append(Check(section, name, NOT_APPLICABLE, reason))

    def _answer(self, msg: p.Message, label: str, timeout_s: float = REPLY_TIMEOUT_S) -> tuple[_Reply, int]:
        """The answer to `msg`; a lost one is retried once with a new seq (SPEC 8) and counted."""
        reply, seq = self.session.request(msg, timeout_s)
        if reply.message is None:
            self.lost.append(label)
            reply, seq = self.session.request(msg, timeout_s)
        if reply.message is None or reply.latency_s is None:
            raise SuiteAbort(
                f"no answer to {label} within {(timeout_s + self.allowance_s) * 1000:.0f} ms, twice"
            )
        self.latencies.append((label, reply.latency_s))
        return reply, seq

    def _acked(self, reply: _Reply, seq: int, msg_id: int) -> bool:
        m = reply.message
        return isinstance(m, p.Ack) and m.ack_seq == seq and m.ack_msg_id == msg_id

    def _nack(
        self, section: str, name: str, frame_or_msg, msg_id: int, code: p.ErrorCode, seq: int | None = None
    ) -> None:
        before = self.session.status()
        if isinstance(frame_or_msg, bytes):
            reply = self.session.request_raw(frame_or_msg, seq)
        else:
            reply, seq = self.session.request(frame_or_msg)
        m = reply.message
        ok = isinstance(m, p.Nack) and m.error == code and m.ack_seq == seq and m.ack_msg_id == msg_id
        if reply.latency_s is not None:
            self.latencies.append((name, reply.latency_s))
        after = self.session.status()
        unchanged = after.state == before.state and after.frequency_hz == before.frequency_hz
        counted = after.rejected == before.rejected + 1
        self.check(
            section,
            name,
            ok and unchanged and counted,
            f"reply {m}, rejected +{after.rejected - before.rejected}, state {before.state}->{after.state}",
        )

    def _silent(self, name: str, frame: bytes, counter: str, seq: int | None) -> None:
        before = self.session.status()
        reply = self.session.request_raw(frame, seq)
        after = self.session.status()
        grew = getattr(after, counter) - getattr(before, counter)
        self.check(
            "4", name, reply.message is None and grew == 1, f"reply {reply.message}, {counter} +{grew}"
        )

    def _rolling(self, heading_rad: float = 0.0, frequency_hz: float = 2.0) -> p.SetRolling:
        """A rolling command inside this driver's own limits."""
        return p.SetRolling(
            frequency_hz=min(frequency_hz, self.config.f_max_hz),
            heading_rad=heading_rad,
            amplitude=min(0.5, self.config.amplitude_max),
        )

    @property
    def samples_field(self) -> bool:
        return bool(self.info.capabilities & p.Capability.FIELD_SAMPLE)

    def _sample(self, label: str = "GET_FIELD_SAMPLE") -> p.FieldSample:
        reply, _ = self._answer(p.GetFieldSample(), label)
        if not isinstance(reply.message, p.FieldSample):
            raise SuiteAbort(
                f"GET_FIELD_SAMPLE answered with {reply.message} (capability FIELD_SAMPLE is set)"
            )
        return reply.message

    # ---- the checks, by SPEC section -----------------------------------------------

    def handshake(self) -> None:
        # a board may still be booting (an Arduino resets when its port opens): HELLO until INFO
        end = self.session.link.now_s() + BOOT_WAIT_S
        reply, _ = self.session.request(p.Hello())
        while reply.message is None and self.session.link.now_s() < end:
            reply, _ = self.session.request(p.Hello())
        if reply.latency_s is not None:
            self.latencies.append(("HELLO", reply.latency_s))
        info = self.expect(
            "9", "HELLO is answered with INFO", reply.message, p.Info, "no INFO: nothing else can be checked"
        )
        self.info = info
        self.session.keepalive_s = KEEPALIVE_FRACTION * info.watchdog_timeout_ms / 1000
        self.check(
            "9",
            "protocol_version is 1",
            info.protocol_version == p.PROTOCOL_VERSION,
            f"{info.protocol_version}",
        )
        self.check(
            "9",
            "definitions_hash matches this host",
            info.definitions_hash == p.DEFINITIONS_HASH,
            f"0x{info.definitions_hash:08X} vs 0x{p.DEFINITIONS_HASH:08X}",
        )
        self.check("9", "coil_count is 1 to 6 (SPEC 7.4)", 1 <= info.coil_count <= 6, f"{info.coil_count}")
        self.check(
            "9",
            "capabilities name only defined bits",
            info.capabilities & ~sum(p.Capability) == 0,
            f"0x{info.capabilities:X}",
        )
        self.check(
            "9",
            f"synthesis_rate_hz is at least {synthesis.MIN_SYNTHESIS_RATE_HZ} (SPEC 7.3)",
            info.synthesis_rate_hz >= synthesis.MIN_SYNTHESIS_RATE_HZ,
            f"{info.synthesis_rate_hz} Hz",
        )

    def messages(self) -> None:
        s = self.session
        reply, _ = self._answer(p.GetConfig(), "GET_CONFIG")
        config = self.expect("6", "GET_CONFIG is answered with CONFIG", reply.message, p.Config, "no CONFIG")
        self.config = p.SetConfig(**{f.name: getattr(config, f.name) for f in config.DEF.fields})
        self.check(
            "6",
            "CONFIG agrees with INFO's limits",
            math.isclose(config.f_max_hz, self.info.f_max_hz)
            and math.isclose(config.amplitude_max, self.info.amplitude_max)
            and config.watchdog_timeout_ms == self.info.watchdog_timeout_ms
            and config.telemetry_period_ms == self.info.telemetry_period_ms,
        )
        try:
            p.validate(self.config)
            valid = self.config.chirality in (-1, 1)
        except p.ProtocolError:
            valid = False
        self.check("6", "CONFIG is a valid configuration", valid, f"{config}")

        reply, seq = self._answer(p.Stop(), "STOP")
        self.check(
            "6",
            "STOP is ACKed (seq and id echoed)",
            self._acked(reply, seq, p.Stop.DEF.id),
            f"{reply.message}",
        )
        reply, seq = self._answer(p.Heartbeat(), "HEARTBEAT")
        self.check("6", "HEARTBEAT is ACKed", self._acked(reply, seq, p.Heartbeat.DEF.id), f"{reply.message}")
        reply, seq = self._answer(self.config, "SET_CONFIG")
        self.check(
            "6",
            "SET_CONFIG (the current one) is ACKed in IDLE",
            self._acked(reply, seq, p.SetConfig.DEF.id),
            f"{reply.message}",
        )

        command = self._rolling(heading_rad=0.5)
        reply, seq = self._answer(command, "SET_ROLLING")
        self.check(
            "6", "SET_ROLLING is ACKed", self._acked(reply, seq, p.SetRolling.DEF.id), f"{reply.message}"
        )
        status = s.status()
        self.check(
            "6",
            "STATUS shows the applied rolling command",
            status.state == p.State.ACTIVE
            and math.isclose(status.frequency_hz, command.frequency_hz, rel_tol=1e-6)
            and math.isclose(status.amplitude, command.amplitude, rel_tol=1e-6)
            and status.last_seq == s.last_accepted_seq,
            f"{status}",
        )
        half = command.amplitude / 2
        reply, seq = self._answer(p.SetStatic(bx=half, by=0.0, bz=-half), "SET_STATIC")
        self.check(
            "6", "SET_STATIC is ACKed", self._acked(reply, seq, p.SetStatic.DEF.id), f"{reply.message}"
        )
        status = s.status()
        self.check("6", "STATUS shows ACTIVE after SET_STATIC", status.state == p.State.ACTIVE, f"{status}")
        reply, seq = self._answer(p.Stop(), "STOP")
        status = s.status()
        self.check(
            "6",
            "STOP leaves IDLE with the field off",
            self._acked(reply, seq, p.Stop.DEF.id)
            and status.state == p.State.IDLE
            and status.frequency_hz == 0
            and status.amplitude == 0,
            f"{status}",
        )

        persists = bool(self.info.capabilities & p.Capability.CONFIG_PERSIST)
        reply, seq = s.request(
            p.SaveConfig(), SAVE_DEADLINE_S
        )  # its own deadline (an EEPROM write), not 5 ms
        m = reply.message
        expected = "ACK (CONFIG_PERSIST set)" if persists else "NACK STORAGE_FAILED (no CONFIG_PERSIST)"
        answered = (
            self._acked(reply, seq, p.SaveConfig.DEF.id)
            if persists
            else (isinstance(m, p.Nack) and m.error == p.ErrorCode.STORAGE_FAILED)
        )
        took = f" after {reply.latency_s * 1000:.1f} ms" if reply.latency_s is not None else ""
        self.check(
            "6",
            f"SAVE_CONFIG in IDLE is answered within {SAVE_DEADLINE_S * 1000:.0f} ms as the capabilities say",
            answered,
            f"expected {expected}, got {m}{took}",
        )

        seqs = s.driver_seqs
        steps = {(b - a) & 0xFFFF for a, b in zip(seqs, seqs[1:])}
        self.check("6", "driver seq increases by one per frame", steps <= {1}, f"steps seen {sorted(steps)}")
        self.check("6", "every frame from the driver decodes", not s.bad_frames, f"{s.bad_frames[:3]}")

    def persistence(self) -> None:
        """SPEC 5: a saved configuration is what a restart loads (RESET stands in for a power cycle)."""
        names = [
            "RESET is ACKed and the driver answers HELLO again",
            "after RESET: IDLE, fault NONE, uptime from 0",
            "the saved configuration, not the one in RAM, is loaded after RESET",
        ]
        caps = self.info.capabilities
        if not caps & p.Capability.CONFIG_PERSIST:
            for name in names:
                self.not_applicable("5", name, "no CONFIG_PERSIST: the driver keeps nothing across restarts")
            return
        if not caps & p.Capability.RESET:
            for name in names:
                self.report.checks.append(
                    Check(
                        "5",
                        name,
                        NOT_VERIFIED,
                        "the driver lacks capability RESET: "
                        "persistence is not verified (power-cycle it to check by hand)",
                    )
                )
            return
        config = self.config
        period = config.telemetry_period_ms
        saved = replace(config, telemetry_period_ms=period + 10 if period <= 990 else period - 10)
        self._answer(saved, "SET_CONFIG")
        reply, seq = self.session.request(p.SaveConfig(), SAVE_DEADLINE_S)
        saved_ok = self._acked(reply, seq, p.SaveConfig.DEF.id)
        self._answer(config, "SET_CONFIG")  # RAM differs from storage now
        booted, status = self._restart()
        self.check("5", names[0], booted, "" if booted else f"no INFO within {BOOT_WAIT_S} s of RESET's ACK")
        self.check(
            "5",
            names[1],
            status.state == p.State.IDLE
            and status.fault == p.Fault.NONE
            and status.uptime_ms <= BOOT_WAIT_S * 1000 + period,
            f"{status}",
        )
        reply, _ = self._answer(p.GetConfig(), "GET_CONFIG")
        loaded = reply.message
        self.check(
            "5",
            names[2],
            saved_ok
            and isinstance(loaded, p.Config)
            and loaded.telemetry_period_ms == saved.telemetry_period_ms,
            f"saved telemetry_period_ms {saved.telemetry_period_ms}, RAM had {period}, loaded {loaded}",
        )
        self._answer(config, "SET_CONFIG (restore)")
        self.session.request(p.SaveConfig(), SAVE_DEADLINE_S)
        self._restart()

    def _restart(self) -> tuple[bool, p.Status]:
        """RESET, then HELLO until INFO; whether it came back, and its first STATUS."""
        reply, seq = self._answer(p.Reset(), "RESET")
        if not self._acked(reply, seq, p.Reset.DEF.id):
            return False, self.session.status()
        end = self.session.link.now_s() + BOOT_WAIT_S
        info = None
        while not isinstance(info, p.Info) and self.session.link.now_s() < end:
            info = self.session.request(p.Hello())[0].message
        self.session.statuses.clear()
        return isinstance(info, p.Info), self.session.status(timeout_s=2.5)

    def receiver_checks(self) -> None:
        s = self.session
        seq = s.next_seq()
        corrupt = bytearray(p.encode(p.Heartbeat(), seq))
        corrupt[-3] ^= 0x55
        self._silent("bad CRC: counted in crc_errors, no reply", bytes(corrupt), "crc_errors", seq)
        self._silent(
            "bad COBS: counted in framing_errors, no reply",
            b"\x00\x05\x01\x02\x03\x00",
            "framing_errors",
            None,
        )
        self._silent(
            "too short: counted in framing_errors, no reply",
            b"\x00\x04\x01\x13\x01\x00",
            "framing_errors",
            None,
        )
        self._silent(
            "too long: counted in framing_errors, no reply",
            b"\x00" + bytes(range(1, 101)) + b"\x00",
            "framing_errors",
            None,
        )
        heartbeat = p.Heartbeat.DEF.id
        rolling = p.SetRolling.DEF.id
        ack = p.Ack.DEF.id
        cases = [
            (
                "wrong version: NACK BAD_VERSION",
                heartbeat,
                b"",
                p.ErrorCode.BAD_VERSION,
                p.PROTOCOL_VERSION + 1,
            ),
            ("undefined id: NACK UNKNOWN_MESSAGE", 0x7F, b"", p.ErrorCode.UNKNOWN_MESSAGE, None),
            (
                "driver-to-host id: NACK UNKNOWN_MESSAGE",
                ack,
                struct.pack("<HB", 1, 2),
                p.ErrorCode.UNKNOWN_MESSAGE,
                None,
            ),
            (
                "driver-to-host id with a wrong length: NACK UNKNOWN_MESSAGE (check 4 before 5)",
                ack,
                b"\x01",
                p.ErrorCode.UNKNOWN_MESSAGE,
                None,
            ),
            ("wrong payload length: NACK BAD_LENGTH", rolling, b"\x00" * 8, p.ErrorCode.BAD_LENGTH, None),
            (
                "NaN: NACK NOT_FINITE",
                rolling,
                _rolling_payload(math.nan, 0.0, 0.5),
                p.ErrorCode.NOT_FINITE,
                None,
            ),
            (
                "infinity: NACK NOT_FINITE",
                rolling,
                _rolling_payload(1.0, math.inf, 0.5),
                p.ErrorCode.NOT_FINITE,
                None,
            ),
            (
                "field beyond messages.toml limits: NACK OUT_OF_RANGE",
                rolling,
                _rolling_payload(1.0, 0.0, 1.5),
                p.ErrorCode.OUT_OF_RANGE,
                None,
            ),
        ]
        for name, msg_id, payload, code, version in cases:
            seq = s.next_seq()
            frame = _raw(msg_id, seq, payload, version=version or p.PROTOCOL_VERSION)
            self._nack("4", name, frame, msg_id, code, seq)
        reply, _ = self._answer(p.Hello(), "HELLO after bad input")
        self.check("4", "driver still answers after bad input", isinstance(reply.message, p.Info))

    def state_machine(self) -> None:
        s, config = self.session, self.config
        self._answer(self._rolling(), "SET_ROLLING")
        self._nack(
            "5", "SET_CONFIG while ACTIVE: NACK BAD_STATE", config, p.SetConfig.DEF.id, p.ErrorCode.BAD_STATE
        )
        self._nack(
            "5",
            "SET_CONFIG while ACTIVE with values out of range: NACK BAD_STATE (check 6 before 7-8)",
            replace(config, chirality=0, f_max_hz=500.0),
            p.SetConfig.DEF.id,
            p.ErrorCode.BAD_STATE,
        )
        self._nack(
            "5",
            "SAVE_CONFIG while ACTIVE: NACK BAD_STATE",
            p.SaveConfig(),
            p.SaveConfig.DEF.id,
            p.ErrorCode.BAD_STATE,
        )
        self._answer(p.Stop(), "STOP")
        self._nack(
            "5",
            "chirality 0: NACK OUT_OF_RANGE",
            replace(config, chirality=0),
            p.SetConfig.DEF.id,
            p.ErrorCode.OUT_OF_RANGE,
        )

        # watchdog: held at the keep-alive pace well past the timeout, then silence
        timeout_s = config.watchdog_timeout_ms / 1000
        self._answer(self._rolling(), "SET_ROLLING")
        before = s.status()
        s.wait(2 * timeout_s)
        held = s.status()
        self.check(
            "5", "HEARTBEAT every timeout/4 keeps the field on", held.state == p.State.ACTIVE, f"{held}"
        )
        s.keepalive_s = None
        fed = self._sample("GET_FIELD_SAMPLE (last feed)") if self.samples_field else None
        if fed is None:
            self._answer(p.Heartbeat(), "HEARTBEAT (last feed)")
        last_feed = s.link.now_s()
        period_s = config.telemetry_period_ms / 1000
        tripped_at = None
        end = last_feed + timeout_s + 3 * period_s + 0.1
        while s.link.now_s() < end:
            status = s.status()
            if status.state != p.State.ACTIVE:
                tripped_at = s.statuses[-1][0]
                break
        after = s.statuses[-1][1]
        self.check(
            "5",
            "silence trips the watchdog: FAULT, fault WATCHDOG, watchdog_trips +1",
            after.state == p.State.FAULT
            and after.fault == p.Fault.WATCHDOG
            and after.watchdog_trips == before.watchdog_trips + 1
            and after.frequency_hz == 0,
            f"{after}",
        )
        name = "the trip comes after the timeout, reported within one telemetry period"
        if tripped_at is None:
            self.check(
                "5", name, False, f"no FAULT STATUS within {(end - last_feed) * 1000:.0f} ms of the last feed"
            )
        else:
            seen_s = tripped_at - last_feed
            # STATUS reports the trip at the first telemetry instant after it (plus its own transmission)
            self.check(
                "5",
                name,
                timeout_s - period_s <= seen_s <= timeout_s + period_s + 0.005 + self.allowance_s,
                f"first FAULT STATUS {seen_s * 1000:.1f} ms after the last feed (timeout {timeout_s * 1000:.0f})",
            )
        self._watchdog_ticks(fed)
        s.keepalive_s = KEEPALIVE_FRACTION * timeout_s
        reply, seq = self._answer(self._rolling(heading_rad=1.0), "SET_ROLLING from FAULT")
        status = s.status()
        self.check(
            "5",
            "SET_ROLLING leaves FAULT for ACTIVE, fault cleared",
            self._acked(reply, seq, p.SetRolling.DEF.id)
            and status.state == p.State.ACTIVE
            and status.fault == p.Fault.NONE,
            f"{status}",
        )
        self._answer(p.Stop(), "STOP")
        status = s.status()
        self.check("5", "STOP returns to IDLE", status.state == p.State.IDLE, f"{status}")

    def _watchdog_ticks(self, fed: p.FieldSample | None) -> None:
        name = "coils off within watchdog_timeout_ms plus one synthesis period (FIELD_SAMPLE ticks)"
        if fed is None:
            self.report.checks.append(Check("7", name, NOT_VERIFIED, "no FIELD_SAMPLE capability"))
            return
        after = self._sample()
        timeout_ticks = self.config.watchdog_timeout_ms * self.info.synthesis_rate_hz // 1000
        elapsed = (after.watchdog_trip_tick - fed.tick) & 0xFFFFFFFF
        early, late = WATCHDOG_TICK_SLACK
        off = after.driven_coils == 0 and not any(after.duty)
        self.check(
            "7",
            name,
            off and timeout_ticks - early <= elapsed <= timeout_ticks + late,
            f"trip {elapsed} ticks after the feed (timeout {timeout_ticks}), coils now {after.duty}",
        )

    def field_synthesis(self) -> None:
        """SPEC 7 through FIELD_SAMPLE: duties against the model, the accumulator's arithmetic and continuity."""
        names = [
            "coils off outside ACTIVE",
            "rolling duties match SPEC 7.2/7.4 (heading, chirality, coil mapping, coil_sign, coil_gain)",
            "the accumulator advances round(f 2^32 / R) per tick",
            "ticks run at synthesis_rate_hz against the host clock (1 %)",
            "phase continuous across a command change",
            "static duties match SPEC 7.4, accumulator holds",
        ]
        if not self.samples_field:
            for name in names:
                self.report.checks.append(
                    Check(
                        "7",
                        name,
                        NOT_VERIFIED,
                        "the driver lacks capability FIELD_SAMPLE: section 7 not verified",
                    )
                )
            return
        s, config, rate = self.session, self.config, self.info.synthesis_rate_hz
        self._answer(p.Stop(), "STOP")
        idle = self._sample()
        self.check("7", names[0], idle.driven_coils == 0 and not any(idle.duty), f"{idle}")
        first = self._rolling(heading_rad=0.7, frequency_hz=3.0)
        self._answer(first, "SET_ROLLING")
        increment = synthesis.phase_increment(first.frequency_hz, rate)
        samples, times = [], []
        for k in range(12):
            s.wait(0.013 * (k + 1))
            samples.append(self._sample())
            times.append(s.link.now_s())
        errors = [
            np.max(
                np.abs(
                    np.array(x.duty)
                    - synthesis.rolling_duties(config, x.phase, first.heading_rad, first.amplitude)
                )
            )
            for x in samples
        ]
        self.check(
            "7",
            names[1],
            max(errors) <= synthesis.DUTY_TOLERANCE,
            f"largest duty error {max(errors):.4f} over {len(samples)} samples "
            f"(tolerance {synthesis.DUTY_TOLERANCE})",
        )
        steps = [
            (b.phase - a.phase - increment * (b.tick - a.tick)) & synthesis.PHASE_MASK
            for a, b in zip(samples, samples[1:])
        ]
        self.check(
            "7",
            names[2],
            not any(steps),
            f"increment {increment}; phase residues {sorted(set(steps))[:3]} over {len(steps)} sample pairs",
        )
        measured = _tick_rate(samples, times)
        self.check(
            "7",
            names[3],
            abs(measured - rate) <= TICK_RATE_TOLERANCE * rate,
            f"{measured:.0f} ticks/s over {times[-1] - times[0]:.2f} s, INFO says {rate} Hz",
        )
        second = self._rolling(heading_rad=-1.2, frequency_hz=first.frequency_hz / 2)
        before = self._sample()
        s.wait(0.005)  # the change lands between the samples, some ticks from each
        self._answer(second, "SET_ROLLING")
        s.wait(0.005)
        after = self._sample()
        old_ticks = synthesis.ticks_taking_effect(
            before.phase,
            after.phase,
            (after.tick - before.tick) & 0xFFFFFFFF,
            increment,
            synthesis.phase_increment(second.frequency_hz, rate),
        )
        self.check(
            "7",
            names[4],
            old_ticks is not None,
            f"samples {after.tick - before.tick} ticks apart; the new increment took over after {old_ticks} ticks",
        )
        bx, by, bz = (0.4 * first.amplitude, -0.3 * first.amplitude, 0.8 * first.amplitude)
        self._answer(p.SetStatic(bx=bx, by=by, bz=bz), "SET_STATIC")
        s.wait(0.005)
        held = [self._sample()]
        s.wait(0.02)
        held.append(self._sample())
        error = max(
            np.max(np.abs(np.array(x.duty) - synthesis.static_duties(config, bx, by, bz))) for x in held
        )
        self.check(
            "7",
            names[5],
            error <= synthesis.DUTY_TOLERANCE and held[0].phase == held[1].phase,
            f"largest duty error {error:.4f}; phase {held[0].phase} -> {held[1].phase}",
        )
        self._answer(p.Stop(), "STOP")

    def limits(self) -> None:
        config = self.config
        f_max = config.f_max_hz
        small = min(0.1, config.amplitude_max)
        reply, seq = self._answer(
            p.SetRolling(frequency_hz=f_max, heading_rad=0.0, amplitude=small), "SET_ROLLING"
        )
        self.check(
            "7.4",
            "SET_ROLLING at f_max (the driver's own) is accepted",
            self._acked(reply, seq, p.SetRolling.DEF.id),
            f"f {f_max} Hz, amplitude {small}: {reply.message}",
        )
        self._answer(p.Stop(), "STOP")
        name = "SET_ROLLING above the configured f_max: NACK OUT_OF_RANGE"
        message_max = cast(float, p.SetRolling.DEF.fields[0].max)
        if f_max < message_max:
            self._nack(
                "7.4",
                name,
                p.SetRolling(frequency_hz=min(message_max, f_max + 1.0), heading_rad=0.0, amplitude=small),
                p.SetRolling.DEF.id,
                p.ErrorCode.OUT_OF_RANGE,
            )
        else:
            self.not_applicable("7.4", name, f"f_max_hz is {f_max}, the message limit: check 8 covers it")
        lowered = replace(config, amplitude_max=min(0.5, config.amplitude_max))
        reply, seq = self._answer(lowered, "SET_CONFIG")
        lowered_ok = self._acked(reply, seq, p.SetConfig.DEF.id)
        self.check("7.4", "SET_CONFIG lowering amplitude_max is ACKed", lowered_ok, f"{reply.message}")
        limit = lowered.amplitude_max
        names = [
            "amplitude above amplitude_max: NACK OUT_OF_RANGE",
            "static component above amplitude_max: NACK OUT_OF_RANGE",
            "the new limit is in force at once",
        ]
        if lowered_ok:
            self._nack(
                "7.4",
                names[0],
                p.SetRolling(frequency_hz=min(1.0, f_max), heading_rad=0.0, amplitude=min(1.0, limit + 0.25)),
                p.SetRolling.DEF.id,
                p.ErrorCode.OUT_OF_RANGE,
            )
            self._nack(
                "7.4",
                names[1],
                p.SetStatic(bx=0.0, by=0.0, bz=-min(1.0, limit + 0.25)),
                p.SetStatic.DEF.id,
                p.ErrorCode.OUT_OF_RANGE,
            )
            reply, _ = self._answer(p.GetConfig(), "GET_CONFIG")
            self.check(
                "7.4",
                names[2],
                isinstance(reply.message, p.Config) and math.isclose(reply.message.amplitude_max, limit),
            )
        else:
            for name in names:
                self.check("7.4", name, False, "not run: the lowered configuration was refused")
        reply, seq = self._answer(config, "SET_CONFIG (restore)")
        self.check(
            "7.4", "the original configuration is restored", self._acked(reply, seq, p.SetConfig.DEF.id)
        )

    def timing(self) -> None:
        s = self.session
        requests = [p.Heartbeat(), p.Hello(), p.GetConfig()]
        while len(self.latencies) < TIMING_ANSWERS:
            msg = requests[len(self.latencies) % len(requests)]
            self._answer(msg, msg.DEF.name)
        deadline = REPLY_DEADLINE_S + self.allowance_s
        values = np.array([v for _, v in self.latencies])
        p50, p99 = np.percentile(values, [50, TIMING_PERCENTILE])
        worst_label, worst = max(self.latencies, key=lambda kv: kv[1])
        self.check(
            "8",
            f"answers: p{TIMING_PERCENTILE} within {deadline * 1000:.1f} ms (5 ms + host allowance "
            f"{self.allowance_s * 1000:.1f} ms), none lost",
            p99 <= deadline and p50 <= REPLY_DEADLINE_S and not self.lost,
            f"p50 {p50 * 1000:.2f} ms, p{TIMING_PERCENTILE} {p99 * 1000:.2f} ms, worst {worst * 1000:.2f} ms "
            f"({worst_label}) over {len(values)} answers, lost {len(self.lost)} {self.lost[:3]}; "
            f"host load {self.report.host.get('load_1min')}",
        )
        self.report.host["answers"] = len(values)
        period_s = self.config.telemetry_period_ms / 1000
        s.statuses.clear()
        s.wait(10 * period_s + period_s / 2)
        times = [t for t, _ in s.statuses]
        name = "STATUS every telemetry_period_ms (+-10 % on average)"
        if len(times) >= 3:
            mean_s = (times[-1] - times[0]) / (len(times) - 1)
            self.check(
                "8",
                name,
                abs(mean_s - period_s) <= TELEMETRY_TOLERANCE * period_s,
                f"mean {mean_s * 1000:.1f} ms over {len(times)} STATUS, configured {period_s * 1000:.0f} ms",
            )
        else:
            self.check("8", name, False, f"{len(times)} STATUS in {11 * period_s:.1f} s")
        uptimes = [m.uptime_ms for _, m in s.statuses]
        self.check(
            "8", "STATUS uptime_ms increases", all(b > a for a, b in zip(uptimes, uptimes[1:])), f"{uptimes}"
        )
        # the driver's own clock, so the host's load does not enter: each STATUS on its due time, none extra
        steps = [b - a for a, b in zip(uptimes, uptimes[1:])]
        period_ms = self.config.telemetry_period_ms
        self.check(
            "8",
            f"STATUS one period apart by the driver's uptime (within {STATUS_JITTER_MS} ms), none extra",
            bool(steps) and all(abs(d - period_ms) <= STATUS_JITTER_MS for d in steps),
            f"uptime steps {sorted(set(steps))} ms, period {period_ms} ms",
        )
        self._telemetry_period_at_once()

    def _telemetry_period_at_once(self) -> None:
        """SPEC 5: a new telemetry period takes effect at once (the next STATUS within one new period)."""
        s, config = self.session, self.config
        slow, fast = 1000, 50
        self._answer(replace(config, telemetry_period_ms=slow), "SET_CONFIG")
        s.status(timeout_s=2.5)
        s.wait(0.3)
        reply, seq = self._answer(replace(config, telemetry_period_ms=fast), "SET_CONFIG")
        changed_at = s.link.now_s()
        s.status(timeout_s=2.5)
        gap = s.statuses[-1][0] - changed_at
        # one new period, the STATUS jitter bound (SPEC 8) and its transmission
        limit_s = (fast + STATUS_JITTER_MS) / 1000 + REPLY_DEADLINE_S + self.allowance_s
        self.check(
            "5",
            f"a new telemetry period takes effect at once ({slow} -> {fast} ms)",
            self._acked(reply, seq, p.SetConfig.DEF.id) and gap <= limit_s,
            f"first STATUS {gap * 1000:.1f} ms after the change (at most {limit_s * 1000:.0f} ms)",
        )
        self._answer(config, "SET_CONFIG (restore)")

    def run(self) -> Report:
        steps: list[Callable[[], None]] = [
            self.handshake,
            self.messages,
            self.persistence,
            self.receiver_checks,
            self.state_machine,
            self.field_synthesis,
            self.limits,
            self.timing,
        ]
        for i, step in enumerate(steps):
            try:
                step()
            except SuiteAbort as exc:
                not_run = ", ".join(later.__name__ for later in steps[i + 1 :]) or "none"
                self.check(
                    "9" if step == self.handshake else "8",
                    f"driver keeps answering ({step.__name__})",
                    False,
                    f"{exc}; not run: {not_run}",
                )
                break
        self.session.keepalive_s = None
        self.session.request(p.Stop())
        return self.report


def _tick_rate(samples: list[p.FieldSample], times: list[float]) -> float:
    """Ticks per host second: the median slope over sample pairs at least half the span apart,
    so one answer delayed by a busy host moves it little."""
    span = times[-1] - times[0]
    slopes = [
        ((b.tick - a.tick) & 0xFFFFFFFF) / (tb - ta)
        for i, (a, ta) in enumerate(zip(samples, times))
        for b, tb in zip(samples[i + 1 :], times[i + 1 :])
        if tb - ta >= span / 2
    ]
    return float(np.median(slopes))


def _host_figures() -> dict:
    """What the timing checks ran on: a loaded machine answers later, the driver is not to blame."""
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {"load_1min": None if load is None else round(load, 2), "cpus": os.cpu_count()}


def run_suite(link: Link, *, latency_allowance_s: float = 0.0) -> Report:
    return ConformanceSuite(link, latency_allowance_s=latency_allowance_s).run()


# ---- CLI --------------------------------------------------------------------------------


def register(sub) -> None:
    rig = sub.add_parser("rig", help="tools for a coil-driver rig")
    rig_sub = rig.add_subparsers(dest="rig_command", required=True, metavar="RIG_COMMAND")
    check = rig_sub.add_parser("check", help="run the SPEC conformance suite against a coil driver")
    check.add_argument("--port", required=True, help="serial port of the driver, e.g. /dev/ttyACM0")
    check.add_argument(
        "--baud", type=option(int, minimum=1), default=500_000, help="baud rate (SPEC: 500000)"
    )
    check.add_argument(
        "--allowance-ms",
        type=option(float, minimum=0.0, maximum=1000.0),
        default=2.0,
        help="latency the host side adds (USB, OS scheduling): added to the 5 ms the p99 of the "
        "answers is judged against and to the 50 ms after which an answer counts as lost "
        "(default 2)",
    )
    check.add_argument("--json", action="store_true", help="print the report as JSON (SPEC section 11)")
    check.set_defaults(func=run_check)


def run_check(args: argparse.Namespace) -> int:
    from cellbot.errors import UserError

    try:
        link = SerialLink(args.port, args.baud)
    except Exception as exc:  # pyserial raises SerialException / OSError / ValueError
        raise UserError(
            f"cannot open {args.port} ({exc}); check the port name and that no other program holds it"
        ) from exc
    try:
        report = run_suite(link, latency_allowance_s=args.allowance_ms / 1000)
    finally:
        link.close()
    print(report.as_json() if args.json else report.text())
    return 0 if report.passed else 1
