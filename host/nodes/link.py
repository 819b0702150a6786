"""The link node: the only process that talks to the coil driver's serial port.

It opens the port (reopening it when it vanishes), runs the driver session
(cellbot.link.session: HELLO/INFO handshake, ACK tracking, reset detection) and
lets through only what the command gate allows (cellbot.link.command_gate:
supervisor stop, refused values, stale commands). It sends each new command at
once, STOP as soon as the gate says field off, and HEARTBEAT while it holds a
command; it publishes the driver's STATUS as FirmwareStatus, and while no
driver is connected a FirmwareStatus twice a second that says why (a port that
is not a coil driver is named for what it does). On shutdown it sends STOP. If the whole host dies, the driver's own watchdog turns the field off.

Port: `serial.port` of the rig file, or the environment variable
CELLBOT_SERIAL_PORT (set by `cellbot up` to the simulator's pty), which wins.

Timing: the serial side (`tick`) runs on a timer thread of its own
(cellbot.nodes.realtime.DeadlineTimer), every TICK_S and at once when a command
arrives (on the simulated clock: on every step and when `next_due_s` says), so
the node's bus heartbeat, logging and zenoh's callbacks never hold up a driver
heartbeat; the supervisor gives the process real-time priority
([supervisor] realtime). A driver heartbeat sent more than HEARTBEAT_SLACK_S after
it was due counts as a missed deadline (in the node heartbeat, `cellbot status`).
"""

from __future__ import annotations

import logging
import os
from typing import cast

import serial

from cellbot import protocol as p

from ..bus.messages import FieldRequest, FirmwareStatus, SupervisorStatus
from ..bus.zenoh_bus import Inbox
from ..control.command import FieldCommand
from ..control.frequency_limit import DRIVER, frequency_limit
from ..link.command_gate import SUPERVISOR_SOURCE, CommandGate
from ..link.session import Acked, Connected, DriverSession, Nacked, Refused, ReplyLost, Resync, Telemetry
from .base import HEARTBEAT_PERIOD_S, Node
from .realtime import DeadlineCounter, DeadlineTimer

log = logging.getLogger("cellbot.link")

PORT_ENV = "CELLBOT_SERIAL_PORT"
REOPEN_INTERVAL_S = 0.5
TICK_S = 0.005  # the serial side's period: the port is read (and a heartbeat due sent) this often
HEARTBEAT_SLACK_S = 0.010  # a driver heartbeat later than due by more than this is a missed deadline
DISCONNECTED_STATUS_PERIOD_S = 0.5


def serial_port_name(rig) -> str:
    return os.environ.get(PORT_ENV) or rig.serial.port


def open_serial_port(name: str, baud: int) -> serial.SerialBase:
    """The driver's port by pyserial URL or device name, non-blocking reads."""
    return serial.serial_for_url(name, baudrate=baud, timeout=0, write_timeout=0.5)


class LinkNode(Node):
    NAME = "link"

    def __init__(self, rig, bus, *, open_port=open_serial_port):
        super().__init__(rig, bus)
        # (name, baud) -> a pyserial-like port; the lockstep rig hands in the simulator's UART
        self.open_port = open_port
        self.port_name = serial_port_name(rig)
        if not self.port_name:
            from ..errors import UserError

            raise UserError(
                f"{rig.source or 'rig file'}: serial.port is empty; set it to the driver's port "
                f"(e.g. /dev/ttyACM0), set {PORT_ENV}, or start the rig with `cellbot up`"
            )
        cfg = rig.serial
        self.session = DriverSession(
            reply_timeout_s=cfg.reply_timeout_ms / 1000,
            allow_definitions_mismatch=cfg.allow_definitions_mismatch,
        )
        self.gate = CommandGate(stale_s=rig.safety.command_stale_ms / 1000)
        self.port: serial.SerialBase | None = None
        self._sent: p.Message | None = None
        self._sent_s = float("-inf")
        self._force_send = False
        self._open_tried_s = float("-inf")
        self._status_s = float("-inf")
        self._supervisor_s: float | None = None
        self._last_reason = ""
        self.heartbeats = DeadlineCounter(HEARTBEAT_SLACK_S)

    # ---- node interface ------------------------------------------------------------

    def setup(self) -> None:
        self._inputs = Inbox(256)
        self.timer: DeadlineTimer | None = None  # live: started by the first step (lockstep never steps)
        self.bus.subscribe(FieldRequest, callback=self._on_input)
        self.bus.subscribe(SupervisorStatus, callback=self._on_input)
        self._status_pub = self.bus.publisher(FirmwareStatus)

    def step(self) -> None:
        """Live: the node's own thread only beats; the timer thread does the work (and its failure ends
        the node)."""
        if self.timer is None:
            self.timer = DeadlineTimer(self.NAME, TICK_S, self.tick, self.bus.clock, next_due=self.next_due_s)
            self.timer.start()
        self.sleep(HEARTBEAT_PERIOD_S)
        self.deadline_misses = self.heartbeats.misses
        if self.timer.failed:
            self.timer.stop()  # raises what the timer thread raised

    def process_pending(self) -> None:
        """One pass now, never waiting (lockstep calls it; live, the timer thread calls `tick`)."""
        self.tick(self.clock())

    def _on_input(self, msg) -> None:
        self._inputs.put(msg)
        if self.timer is not None:
            self.timer.kick()

    def tick(self, now: float) -> None:
        """One pass of the serial side: (re)open the port when due, take the bus input, serve the driver
        (replies, the command the gate allows, HEARTBEAT when due), say why when disconnected."""
        if self.port is None and now - self._open_tried_s >= REOPEN_INTERVAL_S:
            self._open(now)
        for msg in self._inputs.drain():
            self._on_bus(msg, now)
        self._check_supervisor(now)
        if self.port is not None:
            try:
                self._serve(now)
            except (serial.SerialException, OSError) as exc:
                self._lost_port(f"serial port {self.port_name} failed: {exc}")
        if not self.session.connected and now - self._status_s >= DISCONNECTED_STATUS_PERIOD_S:
            self._publish_status()  # the driver sends no STATUS: say why, twice a second

    def next_due_s(self) -> float:
        """When `tick` must run next if no input comes: a tick on while the port, the handshake or a reply
        is pending, else the next heartbeat, stale command or silent supervisor. On the simulated clock
        the timer runs it at these times and on every step (serial bytes arrive only with a step), so
        the simulator can step on to the next frame instead of a tick at a time."""
        now = self.clock()
        if self.port is None:
            return self._open_tried_s + REOPEN_INTERVAL_S
        if not self.session.connected or self.session.awaiting_reply:
            return now + TICK_S
        due = [self._sent_s + self._heartbeat_s()]
        changes = [self.gate.stale_after_s]  # after these the field goes off (unless it is off already)
        if self._supervisor_s is not None:
            changes.append(self._supervisor_s + self.rig.safety.node_silent_ms / 1000)
        due += [t + TICK_S for t in changes if t + TICK_S > now]
        return min(due)

    def teardown(self) -> None:
        timer = getattr(self, "timer", None)
        if timer is not None and not timer.failed:
            timer.stop()
        if self.port is None:
            return
        try:
            if self.session.connected:
                self.port.write(self.session.send(p.Stop(), self.clock()))
                self.port.flush()
                log.info("teardown: STOP sent")
        except (serial.SerialException, OSError) as exc:
            log.warning("teardown: could not send STOP (%s); the driver's watchdog turns the field off", exc)
        finally:
            self.port.close()
            self.port = None

    # ---- bus input ---------------------------------------------------------------------

    def _on_bus(self, msg, now: float) -> None:
        if isinstance(msg, SupervisorStatus):
            self._supervisor_s = now
            if msg.safe:
                self.gate.supervisor_stop(msg.reason)
            else:
                self.gate.supervisor_clear()
            return
        if msg.source == SUPERVISOR_SOURCE:
            if msg.is_field_off:
                self.gate.supervisor_stop(msg.reason)
            return  # only SupervisorStatus(safe=False) clears a supervisor stop
        command = FieldCommand(msg.frequency_hz, msg.heading_rad, msg.amplitude)
        problem = self.gate.offer(command, now, msg.reason)
        if problem:
            log.warning(
                "refused command from %s (seq %d): %s; sending STOP", msg.source or "?", msg.seq, problem
            )
        self._force_send = True

    def _check_supervisor(self, now: float) -> None:
        """Once a supervisor has been seen, its silence holds the field off too."""
        silent_s = self.rig.safety.node_silent_ms / 1000
        if self._supervisor_s is not None and now - self._supervisor_s > silent_s:
            self.gate.supervisor_stop(f"supervisor silent for more than {silent_s * 1000:.0f} ms")

    # ---- serial side ---------------------------------------------------------------------

    def _open(self, now: float) -> None:
        self._open_tried_s = now
        try:
            self.port = self.open_port(self.port_name, self.rig.serial.baud)
        except (serial.SerialException, OSError, ValueError) as exc:
            self.session.detail = f"cannot open {self.port_name}: {exc}"
            return
        log.info("opened %s", self.port_name)
        self._sent = None
        try:
            self.port.write(self.session.open(now))
        except (serial.SerialException, OSError) as exc:  # e.g. a write timeout: nobody reads the port
            self._lost_port(f"serial port {self.port_name} failed on open: {exc}")
            return
        self._publish_status()

    def _lost_port(self, reason: str) -> None:
        log.warning("%s; reopening", reason)
        try:
            cast(serial.SerialBase, self.port).close()
        except (serial.SerialException, OSError):
            pass
        self.port = None
        self.session.close()
        self.session.detail = reason
        self.gate.forget(self.clock())
        self._publish_status()

    def _serve(self, now: float) -> None:
        port = cast(serial.Serial, self.port)  # served only while open
        out = bytearray()
        waiting = port.in_waiting
        if waiting:
            reply, events = self.session.receive(port.read(waiting), now)
            out += reply
            for event in events:
                self._on_session(event, now)
        reply, events = self.session.poll(now)
        out += reply
        for event in events:
            self._on_session(event, now)
        if self.session.connected:
            out += self._command_bytes(now)
        if out:
            port.write(bytes(out))

    def _command_bytes(self, now: float) -> bytes:
        decision = self.gate.decide(now)
        if decision.reason != self._last_reason:
            if decision.reason:
                log.info("field off: %s", decision.reason)
            self._last_reason = decision.reason
            self.detail = decision.reason
        if self._force_send or decision.message != self._sent:
            self._force_send = False
            self._sent, self._sent_s = decision.message, now
            return self.session.send(decision.message, now)
        if now - self._sent_s >= self._heartbeat_s():
            self.heartbeats.check(self._sent_s + self._heartbeat_s(), now)
            self._sent_s = now
            return self.session.send(p.Heartbeat(), now)
        return b""

    def _heartbeat_s(self) -> float:
        period_s = self.rig.serial.heartbeat_ms / 1000
        info = self.session.info
        return min(period_s, info.watchdog_timeout_ms / 3000) if info else period_s

    def _on_session(self, event, now: float) -> None:
        if isinstance(event, Telemetry):
            self._publish_status()
        elif isinstance(event, Connected):
            info = event.info
            log.info(
                "connected: firmware %d.%d.%d, f_max %.1f Hz, watchdog %d ms",
                info.firmware_major,
                info.firmware_minor,
                info.firmware_patch,
                info.f_max_hz,
                info.watchdog_timeout_ms,
            )
            self.gate.set_driver_limits(info.f_max_hz, info.amplitude_max)
            limit = frequency_limit(self.rig.control.f_max_hz, driver_hz=info.f_max_hz)
            if limit.source == DRIVER:
                log.warning(
                    "the driver's f_max %s is below the rig file's: commands above it are refused", limit
                )
            self.gate.forget(now)
            self._sent, self._force_send = None, True  # STOP first: a known state before any command
            self._publish_status()
        elif isinstance(event, Refused):
            log.error("driver refused: %s", event.reason)
            self._publish_status()
        elif isinstance(event, Resync):
            log.warning("re-handshake: %s; the previous command is dropped", event.reason)
            self.gate.forget(now)
            self._sent = None
            self._publish_status()
        elif isinstance(event, Nacked):
            log.warning("driver NACKed %s: %s", event.message.DEF.name, _name(p.ErrorCode, event.error))
            if not isinstance(event.message, (p.Stop, p.Heartbeat)):
                self.gate.refuse_current(
                    f"driver NACKed {event.message.DEF.name} ({_name(p.ErrorCode, event.error)})"
                )
        elif isinstance(event, ReplyLost):
            log.warning("no reply to %s", event.message.DEF.name)
        elif isinstance(event, Acked):
            pass

    def _publish_status(self) -> None:
        self._status_s = self.clock()
        s = self.session.last_status
        link_counters = self.session.counters.as_dict()
        link_counters["refused_commands"] = self.gate.refused
        problem = self.session.handshake_problem(self._status_s)
        if problem:
            problem = (
                f"{self.port_name}: {problem}; check it with `cellbot rig check --port {self.port_name}`"
            )
        msg = FirmwareStatus(
            link=self.session.state,
            nacks=self.session.counters.nacks,
            detail=problem or self.session.detail or self.detail,
        )
        if s is not None and self.port is not None:
            msg.state, msg.fault = _name(p.State, s.state), _name(p.Fault, s.fault)
            msg.uptime_ms, msg.last_seq = s.uptime_ms, s.last_seq
            msg.frequency_hz, msg.heading_rad, msg.amplitude = s.frequency_hz, s.heading_rad, s.amplitude
            driver = {
                k: getattr(s, k)
                for k in (
                    "frames_ok",
                    "crc_errors",
                    "framing_errors",
                    "rejected",
                    "watchdog_trips",
                    "isr_load_permille",
                )
            }
            msg.counters = {"driver": driver, "link": link_counters}
        else:
            msg.counters = {"link": link_counters}
        self._status_pub.put(msg)


def _name(enum_type, value) -> str:
    try:
        return enum_type(value).name
    except ValueError:
        return str(value)
