"""The coil driver's firmware, emulated in Python: bytes in, bytes out, duties out.

A pure object with the simulator's firmware back-end interface (`write`, `read`,
`advance_to`, `time_s`, `close`), reproducing the reference firmware's
semantics: receiver checks and counters, the IDLE/ACTIVE/FAULT state machine,
the command watchdog, periodic STATUS, and the synthesis interrupt's 32-bit
phase accumulator at a fixed rate R. Time is counted in synthesis ticks
(tick n is at n / R seconds); the synthesis of a whole interval is one numpy
evaluation, so lockstep runs are limited by arithmetic, not by Python loops.

Timing model: host bytes are handled at the driver's current time (replies are
ready at once, well inside the 5 ms the SPEC allows); a new field is applied
from the next synthesis tick, while STOP and a watchdog trip turn the coils off
at once. As on the reference firmware, the accumulator advances only while a
rolling field is synthesised (it holds through STOP, trips and static fields),
and a STATUS is due every telemetry period counted from the previous due time
(a new period restarts the count at once). RESET restarts the driver right
after its ACK, as power-up does: uptime, seq, counters and the accumulator
from 0, the saved configuration loaded, the rest of that write lost.
Config persistence (the EEPROM): a JSON file when `config_path` is given
(read at boot, written by SAVE_CONFIG; missing or corrupt means defaults, as on
the reference driver), otherwise memory that lasts as long as the emulator.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import asdict
from pathlib import Path
from typing import Any, cast

import numpy as np

from cellbot import protocol as p
from cellbot.protocol import synthesis
from cellbot.protocol.synthesis import phase_increment

from .backend import DriverBackend

COIL_COUNT = 6
FIRMWARE_VERSION = (0, 1, 0)
DEFAULT_RATE_HZ = 8_000
CAPABILITIES = (
    p.Capability.ROLLING
    | p.Capability.STATIC
    | p.Capability.CONFIG_PERSIST
    | p.Capability.FIELD_SAMPLE
    | p.Capability.RESET
)
DEFAULT_CONFIG = p.DEFAULT_CONFIG
CONFIG_FILE_FORMAT = "cellbot-driver-config"
CONFIG_FILE_VERSION = 1

_OFF = np.zeros(COIL_COUNT)
# Messages a driver refuses with BAD_STATE while ACTIVE (SPEC 4 check 6): no config change under a field.
_NOT_WHILE_ACTIVE = (p.SetConfig, p.SaveConfig)


def check_config(config: p.SetConfig) -> None:
    """Raise the ProtocolError (OUT_OF_RANGE / NOT_FINITE) a driver refuses `config` with."""
    p.validate(config)
    if config.chirality == 0:
        raise p.OutOfRange("SET_CONFIG.chirality = 0, must be +1 or -1", msg_id=p.SetConfig.DEF.id)


class ConfigFile:
    """The emulated EEPROM: the saved configuration as versioned JSON."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def load(self) -> p.SetConfig | None:
        """The saved configuration; None (boot with defaults, as the SPEC says) if none or corrupt."""
        if not self.path.exists():
            return None
        try:
            raw = json.loads(self.path.read_text())
            return self._parse(raw)
        except (OSError, ValueError, TypeError, p.ProtocolError) as exc:
            warnings.warn(f"{self.path}: {exc}; booting with the default configuration", stacklevel=2)
            return None

    def _parse(self, raw) -> p.SetConfig:
        header = (raw.get("format"), raw.get("version")) if isinstance(raw, dict) else None
        if header != (CONFIG_FILE_FORMAT, CONFIG_FILE_VERSION):
            raise ValueError(
                f"expected format {CONFIG_FILE_FORMAT!r} version {CONFIG_FILE_VERSION}, found {header}"
            )
        fields = {f.name: raw.get(f.name) for f in p.SetConfig.DEF.fields}
        missing = [name for name, value in fields.items() if value is None]
        if missing:
            raise ValueError(f"missing field(s) {', '.join(missing)}")
        for name in ("coil_gain", "coil_sign"):
            if not isinstance(fields[name], list) or len(fields[name]) != COIL_COUNT:
                raise ValueError(f"{name} must be a list of {COIL_COUNT} numbers (+X -X +Y -Y +Z -Z)")
        values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
        config = p.SetConfig(**values)
        check_config(config)
        return config

    def save(self, config: p.SetConfig) -> None:
        """Write atomically (a crash never leaves half a file). Raises OSError on failure."""
        body = {"format": CONFIG_FILE_FORMAT, "version": CONFIG_FILE_VERSION, **asdict(config)}
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(body, indent=2) + "\n")
        tmp.replace(self.path)


class MemoryStorage:
    """The emulated EEPROM without a file: it survives RESET, not the emulator object."""

    def __init__(self):
        self._config: p.SetConfig | None = None

    def load(self) -> p.SetConfig | None:
        return self._config

    def save(self, config: p.SetConfig) -> None:
        self._config = config


class FirmwareEmulator(DriverBackend):
    """The reference coil-driver firmware as a lockstep back end.

    Parameters: `rate_hz` synthesis rate R; `rig_id` reported in INFO;
    `config_path` persistent storage (None: in memory, across RESET); `boot_fault`
    Fault.RESET to emulate a boot after a hardware watchdog or brown-out reset.
    """

    def __init__(
        self,
        *,
        rate_hz: int = DEFAULT_RATE_HZ,
        rig_id: int = 0,
        config_path: Path | None = None,
        boot_fault: p.Fault = p.Fault.NONE,
    ):
        if int(rate_hz) != rate_hz or rate_hz < synthesis.MIN_SYNTHESIS_RATE_HZ:
            raise ValueError(
                f"rate_hz is {rate_hz}; the synthesis rate must be an integer >= "
                f"{synthesis.MIN_SYNTHESIS_RATE_HZ} Hz"
            )
        if boot_fault not in (p.Fault.NONE, p.Fault.RESET):
            raise ValueError(f"boot_fault is {boot_fault!r}; a driver boots with fault NONE or RESET")
        super().__init__()
        self.rate_hz = int(rate_hz)
        self.rig_id = int(rig_id)
        self._storage = ConfigFile(config_path) if config_path is not None else MemoryStorage()
        self._tick = 0
        self._boot(p.Fault(boot_fault))

    def _boot(self, fault: p.Fault) -> None:
        """Power-up (or a requested RESET, at tick `self._tick`): everything but the storage starts over."""
        saved = self._storage.load()
        self.config: p.SetConfig = saved or DEFAULT_CONFIG
        self._decoder = p.StreamDecoder(check=False)
        self._tx_seq = 0
        self._boot_tick = self._tick  # uptime, FIELD_SAMPLE ticks and the STATUS schedule count from here
        self._last_feed_tick = self._tick
        self._next_status_ms = self.config.telemetry_period_ms
        self.state = p.State.IDLE
        self.fault = fault
        self.last_seq = 0
        self.frames_ok = self.crc_errors = self.framing_errors = self.rejected = self.watchdog_trips = 0
        self._watchdog_trip_tick = 0
        self._phase = 0
        self._field_off()
        self._duty = _OFF.copy()
        self._restart_pending = False

    # ---- back-end interface ----------------------------------------------------

    def write(self, data: bytes) -> None:
        for item in self._decoder.feed(data):
            self._receive(item)
            if self._restart_pending:  # bytes after RESET's ACK arrive during the restart: lost
                self._boot(p.Fault.NONE)
                return

    def advance_to(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        self._check_forward(t_s)
        times, duties = [np.array([self._time_s])], [self._duty[None, :]]
        end_tick = math.floor(t_s * self.rate_hz + 1e-6)
        while self._tick < end_tick:
            status_tick = self._boot_tick + self._ticks(
                self._next_status_ms
            )  # first tick whose uptime reaches it
            stop = min(end_tick, status_tick)
            watchdog_tick = self._last_feed_tick + self._watchdog_ticks()
            trips = self.state == p.State.ACTIVE and watchdog_tick <= stop
            if trips:
                stop = watchdog_tick
            self._synthesize(stop - 1 if trips else stop, times, duties)
            self._tick = stop
            if trips:
                self._trip_watchdog()
                times.append(np.array([stop / self.rate_hz]))
                duties.append(self._duty[None, :])
            if stop == status_tick:
                self._next_status_ms += (
                    self.config.telemetry_period_ms
                )  # a new period counts from the next one
                self._send(self.status_message())
        self._time_s = float(t_s)
        # a tick within rounding of t_s ran in this call; its time must not pass t_s (samples never go backwards)
        return np.minimum(np.concatenate(times), self._time_s), np.concatenate(duties)

    def close(self) -> None:
        """Nothing to release: the emulator holds no OS resources."""

    # ---- observation -------------------------------------------------------------

    def status_message(self) -> p.Status:
        """The STATUS the driver would send now."""
        return p.Status(
            state=int(self.state),
            fault=int(self.fault),
            last_seq=self.last_seq,
            uptime_ms=self._uptime_ms() & 0xFFFFFFFF,
            frequency_hz=self._frequency_hz,
            heading_rad=self._heading_rad,
            amplitude=self._amplitude,
            frames_ok=self.frames_ok & 0xFFFFFFFF,
            crc_errors=self.crc_errors & 0xFFFFFFFF,
            framing_errors=self.framing_errors & 0xFFFFFFFF,
            rejected=self.rejected & 0xFFFFFFFF,
            watchdog_trips=self.watchdog_trips & 0xFFFFFFFF,
            isr_load_permille=0,
            replies_dropped=0,  # the emulator's output is never full
        )

    def field_sample(self) -> p.FieldSample:
        """The FIELD_SAMPLE the driver would send now: the newest tick's accumulator and duties."""
        return p.FieldSample(
            tick=(self._tick - self._boot_tick) & 0xFFFFFFFF,
            phase=self._phase,
            driven_coils=self._driven_coils(),
            watchdog_trip_tick=self._watchdog_trip_tick & 0xFFFFFFFF,
            duty=tuple(float(d) for d in self._duty),
        )

    # ---- receiver ------------------------------------------------------------------

    def _receive(self, item: p.Packet | p.ProtocolError) -> None:
        if isinstance(item, p.FramingError):
            self.framing_errors += 1
            return
        if isinstance(item, p.CrcError):
            self.crc_errors += 1
            return
        self.frames_ok += 1
        if isinstance(item, p.ProtocolError):
            # framing and CRC errors (no reply due) are counted above; every other one has its NACK code
            error = cast(p.ErrorCode, item.error)
            known = None if item.msg_id is None else p.MESSAGE_CLASSES.get(item.msg_id)
            if (
                isinstance(item, p.BadLength)
                and known is not None
                and known.DEF.direction != "host_to_driver"
            ):
                error = p.ErrorCode.UNKNOWN_MESSAGE  # unknown to the driver, whatever its length
            self._nack(item.seq, item.msg_id, error)
            return
        msg, seq = item.message, item.seq
        if msg.DEF.direction != "host_to_driver":
            self._nack(seq, msg.DEF.id, p.ErrorCode.UNKNOWN_MESSAGE)
            return
        if isinstance(msg, _NOT_WHILE_ACTIVE) and self.state == p.State.ACTIVE:
            self._nack(seq, msg.DEF.id, p.ErrorCode.BAD_STATE)
            return
        try:
            p.validate(msg, seq)
        except p.ProtocolError as exc:
            self._nack(seq, msg.DEF.id, cast(p.ErrorCode, exc.error))
            return
        reply = self._handle(msg)
        if isinstance(reply, p.ErrorCode):
            self._nack(seq, msg.DEF.id, reply)
            return
        self.last_seq = seq
        self._last_feed_tick = self._tick
        self._send(reply if reply is not None else p.Ack(ack_seq=seq, ack_msg_id=msg.DEF.id))

    def _handle(self, msg: p.Message) -> p.Message | p.ErrorCode | None:
        """Apply one valid host message: its reply (None for ACK) or the NACK code."""
        cfg = self.config
        if isinstance(msg, p.Hello):
            return self._info()
        if isinstance(msg, p.GetConfig):
            return p.Config(**asdict(cfg))
        if isinstance(msg, p.GetFieldSample):
            return self.field_sample()
        if isinstance(msg, p.SetRolling):
            if msg.frequency_hz > cfg.f_max_hz or msg.amplitude > cfg.amplitude_max:
                return p.ErrorCode.OUT_OF_RANGE
            self._mode = "rolling"
            self._frequency_hz, self._heading_rad, self._amplitude = (
                msg.frequency_hz,
                msg.heading_rad,
                msg.amplitude,
            )
            self._increment = self._phase_increment(msg.frequency_hz)
            self._enter_active()
        elif isinstance(msg, p.SetStatic):
            if max(abs(msg.bx), abs(msg.by), abs(msg.bz)) > cfg.amplitude_max:
                return p.ErrorCode.OUT_OF_RANGE
            self._field_off()
            self._mode = "static"
            self._static_field = np.array([msg.bx, msg.by, msg.bz])
            # no frequency; direction and magnitude stand in for heading and amplitude (float32, as on the AVR)
            b = np.array([msg.bx, msg.by, msg.bz], dtype=np.float32)
            self._heading_rad = float(np.arctan2(b[1], b[0]))
            self._amplitude = float(np.sqrt(np.dot(b, b)))
            self._enter_active()
        elif isinstance(msg, p.Stop):
            self._field_off()
            self._duty = _OFF.copy()
            self.state, self.fault = p.State.IDLE, p.Fault.NONE
        elif isinstance(msg, p.Reset):
            self._restart_pending = True  # after the ACK is sent
        elif isinstance(msg, p.SetConfig):
            try:
                check_config(msg)
            except p.ProtocolError as exc:
                return exc.error
            if msg.telemetry_period_ms != cfg.telemetry_period_ms:  # at once: the period restarts now
                self._next_status_ms = self._uptime_ms() + msg.telemetry_period_ms
            self.config = msg
        elif isinstance(msg, p.SaveConfig):
            try:
                self._storage.save(self.config)
            except OSError:
                return p.ErrorCode.STORAGE_FAILED
        return None  # HEARTBEAT and the commands above: ACK

    def _nack(self, seq: int | None, msg_id: int | None, error: p.ErrorCode) -> None:
        self.rejected += 1
        self._send(p.Nack(ack_seq=seq or 0, ack_msg_id=msg_id or 0, error=int(error)))

    def _send(self, msg: p.Message) -> None:
        self._out += p.encode(msg, self._tx_seq, check=False)
        self._tx_seq = (self._tx_seq + 1) & 0xFFFF

    def _info(self) -> p.Info:
        major, minor, patch = FIRMWARE_VERSION
        return p.Info(
            protocol_version=p.PROTOCOL_VERSION,
            firmware_major=major,
            firmware_minor=minor,
            firmware_patch=patch,
            definitions_hash=p.DEFINITIONS_HASH,
            rig_id=self.rig_id,
            capabilities=int(CAPABILITIES),
            coil_count=COIL_COUNT,
            f_max_hz=self.config.f_max_hz,
            amplitude_max=self.config.amplitude_max,
            watchdog_timeout_ms=self.config.watchdog_timeout_ms,
            telemetry_period_ms=self.config.telemetry_period_ms,
            synthesis_rate_hz=self.rate_hz,
        )

    # ---- state machine ---------------------------------------------------------------

    def _enter_active(self) -> None:
        self.state, self.fault = p.State.ACTIVE, p.Fault.NONE

    def _field_off(self) -> None:
        """Synthesis parameters of 'no field'; the phase accumulator keeps its value."""
        self._mode = "off"
        self._increment = 0
        self._frequency_hz = self._heading_rad = self._amplitude = 0.0
        self._static_field = np.zeros(3)

    def _trip_watchdog(self) -> None:
        self._field_off()
        self._duty = _OFF.copy()
        self.state, self.fault = p.State.FAULT, p.Fault.WATCHDOG
        self.watchdog_trips += 1
        self._watchdog_trip_tick = self._tick - self._boot_tick

    def _uptime_ms(self) -> int:
        return (self._tick - self._boot_tick) * 1000 // self.rate_hz

    def _watchdog_ticks(self) -> int:
        return self._ticks(self.config.watchdog_timeout_ms)

    def _phase_increment(self, frequency_hz: float) -> int:
        return phase_increment(frequency_hz, self.rate_hz)

    def _driven_coils(self) -> int:
        """Bit i: coil i's enables high (ACTIVE, and the command gives it a non-zero peak duty)."""
        if self.state != p.State.ACTIVE:
            return 0
        if self._mode == "rolling":
            heading, amplitude = self._heading_rad, self._amplitude
            peak = [abs(amplitude * math.cos(heading)), abs(amplitude * math.sin(heading)), amplitude]
        else:
            peak = np.abs(self._static_field)
        duty = synthesis.coil_duties([peak], self.config.coil_gain, self.config.coil_sign)[0]
        return sum(1 << i for i, d in enumerate(duty) if d != 0)

    def _ticks(self, ms: int) -> int:
        return -(-ms * self.rate_hz // 1000)  # ceil: never earlier than the configured time

    # ---- synthesis ---------------------------------------------------------------------

    def _synthesize(self, last_tick: int, times: list, duties: list) -> None:
        """Run the synthesis interrupt for ticks (self._tick, last_tick]; append duty changes."""
        count = last_tick - self._tick
        if count <= 0:
            return
        if self._mode == "rolling" and self._increment != 0:
            steps = np.arange(1, count + 1, dtype=np.uint64)
            phases = (np.uint64(self._phase) + np.uint64(self._increment) * steps) & np.uint64(
                synthesis.PHASE_MASK
            )
            self._phase = int(phases[-1])
            duty = self._coil_duties(self._field_at(phases))
            times.append((self._tick + np.arange(1, count + 1)) / self.rate_hz)
            duties.append(duty)
            self._duty = duty[-1].copy()
            return
        if self._mode == "rolling":
            duty = self._coil_duties(self._field_at(np.array([self._phase], dtype=np.uint64)))[0]
        elif self._mode == "static":
            duty = self._coil_duties(self._static_field[None, :])[0]
        else:
            duty = _OFF
        if not np.array_equal(duty, self._duty):
            times.append(np.array([(self._tick + 1) / self.rate_hz]))
            duties.append(duty[None, :])
            self._duty = duty.copy()

    def _field_at(self, phases: np.ndarray) -> np.ndarray:
        """Rolling field B (k, 3) at accumulator values `phases` (SPEC 7.2)."""
        return synthesis.rolling_field(phases, self._heading_rad, self._amplitude, self.config.chirality)

    def _coil_duties(self, field: np.ndarray) -> np.ndarray:
        """duty[i] = clamp(coil_sign[i] * coil_gain[i] * B[axis(i)], -1, 1) (SPEC 7.4)."""
        return synthesis.coil_duties(field, self.config.coil_gain, self.config.coil_sign)
