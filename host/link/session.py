"""The host's side of one coil-driver session, as a pure state machine (no port, no clock).

Bytes and times go in, bytes to write and events come out, so the handshake,
acknowledgement tracking and reset detection are tested without a serial port.
The link node feeds it what the port reads and writes what it returns.

States: `disconnected` (no port) -> `handshake` (HELLO sent, waiting for INFO;
HELLO is repeated every `hello_interval_s`, which also covers Arduino's reset on
port open) -> `connected` (INFO checked: protocol version and definitions hash,
SPEC section 9) or `refused` (an incompatible driver: nothing is ever sent).
While connected, a command without ACK/NACK within `reply_timeout_s` is resent
once (SPEC section 8) if nothing newer was sent since; `lost_replies_to_resync`
lost replies in a row, STATUS uptime going backwards or an INFO nobody asked for
mean the driver restarted or the line broke: the session forgets every pending
command and handshakes again (`Resync` event), so the caller never resends a
command from before the reset. A handshake without INFO for a while says what
the port does instead (`handshake_problem`: echoes, other bytes, silence).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from cellbot import protocol as p

UPTIME_WRAP_MS = 1 << 32
HANDSHAKE_DIAGNOSIS_S = 2.0  # no INFO after this long: say what the port does instead
# An uptime decrease larger than this is a reset, not the u32 wrap after 49.7 days.
UPTIME_WRAP_SLACK_MS = 60_000


@dataclass(frozen=True)
class Connected:
    info: p.Info


@dataclass(frozen=True)
class Refused:
    reason: str


@dataclass(frozen=True)
class Resync:
    """The session restarts its handshake; pending commands are forgotten."""

    reason: str


@dataclass(frozen=True)
class Telemetry:
    status: p.Status


@dataclass(frozen=True)
class Acked:
    message: p.Message


@dataclass(frozen=True)
class Nacked:
    message: p.Message
    error: p.ErrorCode | int  # an int when the code is not one this host knows


@dataclass(frozen=True)
class ReplyLost:
    message: p.Message


@dataclass(frozen=True)
class BadFrame:
    error: p.ProtocolError


@dataclass
class _Pending:
    message: p.Message
    sent_s: float
    resent: bool = False


@dataclass
class SessionCounters:
    sent: int = 0
    acks: int = 0
    nacks: int = 0
    resent: int = 0
    lost: int = 0
    bad_frames: int = 0
    resyncs: int = 0
    handshakes: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class DriverSession:
    """One session with a coil driver; see the module docstring for the states."""

    reply_timeout_s: float = 0.05
    hello_interval_s: float = 0.2
    lost_replies_to_resync: int = 3
    allow_definitions_mismatch: bool = False
    state: str = "disconnected"
    info: p.Info | None = None
    last_status: p.Status | None = None
    detail: str = ""
    counters: SessionCounters = field(default_factory=SessionCounters)

    def __post_init__(self) -> None:
        self._decoder = p.StreamDecoder()
        self._seq = 0
        self._pending: dict[int, _Pending] = {}
        self._newest_seq = -1  # the seq of the newest command sent; -1 before the first
        self._hello_s = float("-inf")
        self._lost_in_row = 0
        self._handshake_s = 0.0
        self._heard = {"bytes": 0, "echoed": 0, "bad": 0}  # what the port sent back during this handshake

    @property
    def connected(self) -> bool:
        return self.state == "connected"

    @property
    def awaiting_reply(self) -> bool:
        """A command sent and neither answered nor given up on yet."""
        return bool(self._pending)

    # ---- what the caller drives ------------------------------------------------

    def open(self, now_s: float) -> bytes:
        """The port is open: start the handshake."""
        self._decoder = p.StreamDecoder()
        self.last_status = None
        return self._start_handshake(now_s)

    def close(self) -> None:
        """The port is gone."""
        self.state, self.info = "disconnected", None
        self._pending.clear()

    def send(self, message: p.Message, now_s: float) -> bytes:
        """Frame a host -> driver message (only while connected; else nothing is sent)."""
        if not self.connected:
            return b""
        data = self._frame(message)
        self._pending[self._newest_seq] = _Pending(message, now_s)
        self.counters.sent += 1
        return data

    def poll(self, now_s: float) -> tuple[bytes, list]:
        """Timeouts: HELLO repeats, one resend of an unanswered command, lost replies."""
        if self.state == "handshake":
            return (self._hello(now_s) if now_s - self._hello_s >= self.hello_interval_s else b""), []
        if not self.connected:
            return b"", []
        out, events = bytearray(), list[object]()
        for seq, pending in list(self._pending.items()):
            if now_s - pending.sent_s < self.reply_timeout_s:
                continue
            del self._pending[seq]
            if not pending.resent and seq == self._newest_seq:
                out += self._frame(pending.message)
                self._pending[self._newest_seq] = _Pending(pending.message, now_s, resent=True)
                self.counters.resent += 1
                continue
            self.counters.lost += 1
            self._lost_in_row += 1
            events.append(ReplyLost(pending.message))
        if self._lost_in_row >= self.lost_replies_to_resync:
            hello, event = self._resync(f"{self._lost_in_row} replies lost in a row", now_s)
            out += hello
            events.append(event)
        return bytes(out), events

    def handshake_problem(self, now_s: float) -> str:
        """Why a handshake gets no INFO after HANDSHAKE_DIAGNOSIS_S ("" before that, or when connected)."""
        if self.state != "handshake" or now_s - self._handshake_s < HANDSHAKE_DIAGNOSIS_S:
            return ""
        waited = f"no INFO reply to HELLO for {now_s - self._handshake_s:.0f} s"
        if self._heard["echoed"]:
            return f"{waited}: the port sends our own frames back (an echo or loopback, not a coil driver)"
        if self._heard["bad"] or self._heard["bytes"]:
            return (
                f"{waited}: the port sends {self._heard['bytes']} bytes that are not cellbot frames "
                "(another device, or the wrong baud rate)"
            )
        return f"{waited}: the port is silent (not a coil driver, not powered, or not flashed)"

    def receive(self, data: bytes, now_s: float) -> tuple[bytes, list]:
        """Bytes the driver sent: (bytes to write back, events)."""
        out, events = bytearray(), []
        if self.state == "handshake":
            self._heard["bytes"] += len(data)
        for item in self._decoder.feed(data):
            if isinstance(item, p.ProtocolError):
                self.counters.bad_frames += 1
                self._heard["bad"] += 1
                events.append(BadFrame(item))
                continue
            if item.message.DEF.direction == "host_to_driver":
                self._heard["echoed"] += 1
                continue
            reply, new_events = self._handle(item.message, now_s)
            out += reply
            events += new_events
        return bytes(out), events

    # ---- internals ------------------------------------------------------------------

    def _handle(self, msg: p.Message, now_s: float) -> tuple[bytes, list]:
        if isinstance(msg, p.Info):
            if self.state == "handshake":
                return b"", [self._check_info(msg)]
            if self.connected:
                hello, event = self._resync("the driver sent INFO unasked (it restarted)", now_s)
                return hello, [event]
            return b"", []
        if isinstance(msg, p.Status):
            return self._status(msg, now_s)
        if isinstance(msg, (p.Ack, p.Nack)):
            pending = self._pending.pop(msg.ack_seq, None)
            if pending is None or pending.message.DEF.id != msg.ack_msg_id:
                return b"", []  # a late answer to something already given up, or not ours
            self._lost_in_row = 0
            if isinstance(msg, p.Ack):
                self.counters.acks += 1
                return b"", [Acked(pending.message)]
            self.counters.nacks += 1
            return b"", [Nacked(pending.message, _error_code(msg.error))]
        return b"", []

    def _status(self, status: p.Status, now_s: float) -> tuple[bytes, list]:
        previous, self.last_status = self.last_status, status
        events: list = [Telemetry(status)]
        if self.connected and previous is not None and _went_backwards(previous.uptime_ms, status.uptime_ms):
            hello, event = self._resync(
                f"driver uptime went back from {previous.uptime_ms} to {status.uptime_ms} ms (it restarted)",
                now_s,
            )
            return hello, events + [event]
        return b"", events

    def _check_info(self, info: p.Info):
        if info.protocol_version != p.PROTOCOL_VERSION:
            self.state, self.info = "refused", info
            self.detail = (
                f"driver speaks protocol version {info.protocol_version}, this host {p.PROTOCOL_VERSION}; "
                "flash a matching firmware or update the host"
            )
            return Refused(self.detail)
        if info.definitions_hash != p.DEFINITIONS_HASH and not self.allow_definitions_mismatch:
            self.state, self.info = "refused", info
            self.detail = (
                f"driver definitions hash 0x{info.definitions_hash:08X} differs from the host's "
                f"0x{p.DEFINITIONS_HASH:08X}: built from other message definitions; reflash the firmware "
                "(or set serial.allow_definitions_mismatch = true to drive it anyway)"
            )
            return Refused(self.detail)
        self.state, self.info, self.detail = "connected", info, ""
        self._lost_in_row = 0
        return Connected(info)

    def _start_handshake(self, now_s: float) -> bytes:
        self.state, self.info = "handshake", None
        self._handshake_s, self._heard = now_s, dict.fromkeys(self._heard, 0)
        self._pending.clear()
        self._lost_in_row = 0
        self.counters.handshakes += 1
        return self._hello(now_s)

    def _resync(self, reason: str, now_s: float) -> tuple[bytes, Resync]:
        self.counters.resyncs += 1
        hello = self._start_handshake(now_s)
        self.detail = reason
        return hello, Resync(reason)

    def _hello(self, now_s: float) -> bytes:
        self._hello_s = now_s
        return self._frame(p.Hello())

    def _frame(self, message: p.Message) -> bytes:
        self._newest_seq = self._seq
        data = p.encode(message, self._seq)
        self._seq = (self._seq + 1) & 0xFFFF
        return data


def _went_backwards(previous_ms: int, now_ms: int) -> bool:
    if now_ms >= previous_ms:
        return False
    return not (previous_ms > UPTIME_WRAP_MS - UPTIME_WRAP_SLACK_MS and now_ms < UPTIME_WRAP_SLACK_MS)


def _error_code(value: int) -> p.ErrorCode | int:
    try:
        return p.ErrorCode(value)
    except ValueError:
        return value
