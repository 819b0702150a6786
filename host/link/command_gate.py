"""Which field the link lets through to the driver right now: the link's safety rules, pure.

Rules, in order of precedence:
1. A supervisor stop holds the field off over any controller command until the
   supervisor clears it (SupervisorStatus with safe = False).
2. A command that is not finite or outside the driver's limits (messages.toml and
   the f_max_hz / amplitude_max the driver reported in INFO) is refused: field off.
3. No accepted command newer than `stale_s` -> field off (the controller died or lags).
4. After a (re)handshake, only a command received after it counts: a command from
   before a driver reset is never sent again.
Otherwise the newest controller command applies. Field off (amplitude 0) is STOP on the wire,
and an accepted command goes as the control core builds it (FieldCommand.to_message).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

from cellbot import protocol as p

from ..control.command import FieldCommand
from ..settings import SafetySettings
from ..settings_file import default_of

SUPERVISOR_SOURCE = "supervisor"
_LIMITS = {  # SET_ROLLING's field limits, (min, max)
    f.name: (f.min, f.max) for f in p.SetRolling.DEF.fields if f.min is not None and f.max is not None
}


@dataclass(frozen=True)
class Decision:
    """The message to hold on the driver and why (reason is "" for a controller command)."""

    message: p.Message
    reason: str

    @property
    def field_off(self) -> bool:
        return isinstance(self.message, p.Stop)


@dataclass
class CommandGate:
    stale_s: float = default_of(SafetySettings, "command_stale_ms") / 1000  # the rig file's, in s
    f_max_hz: float = _LIMITS["frequency_hz"][1]
    amplitude_max: float = _LIMITS["amplitude"][1]

    def __post_init__(self) -> None:
        self._command: p.SetRolling | None = None
        self._command_s = float("-inf")
        self._valid_after_s = float("-inf")
        self._held: str = ""
        self._refusal: str = ""
        self._stop_reason = "controller: field off"
        self.refused = 0

    def set_driver_limits(self, f_max_hz: float, amplitude_max: float) -> None:
        """The limits the driver reported in INFO (the stricter of them and the protocol's apply)."""
        self.f_max_hz = min(float(f_max_hz), _LIMITS["frequency_hz"][1])
        self.amplitude_max = min(float(amplitude_max), _LIMITS["amplitude"][1])

    def offer(self, command: FieldCommand, now_s: float, reason: str = "") -> str:
        """A controller command arrived. Returns "" if accepted, else why it was refused."""
        if command.is_field_off:
            self._command, self._command_s, self._refusal = None, now_s, ""
            self._stop_reason = reason or "controller: field off"
            return ""
        problem = self._problem(command.frequency_hz, command.heading_rad, command.amplitude)
        if problem:
            self.refused += 1
            self._command, self._command_s, self._refusal = None, now_s, f"refused command: {problem}"
            return problem
        self._command = cast(p.SetRolling, command.to_message())  # not field off: SET_ROLLING
        self._command_s, self._refusal = now_s, ""
        return ""

    def refuse_current(self, reason: str) -> None:
        """The driver refused the current command: field off until the next accepted one."""
        self._command, self._refusal = None, reason

    def supervisor_stop(self, reason: str) -> None:
        self._held = reason or "supervisor stop"

    def supervisor_clear(self) -> None:
        self._held = ""

    @property
    def held(self) -> str:
        return self._held

    def forget(self, now_s: float) -> None:
        """A (re)handshake at now_s: commands received up to now are never sent."""
        self._command, self._valid_after_s = None, now_s

    @property
    def stale_after_s(self) -> float:
        """From just after this time the last command counts as stale (-inf before any)."""
        return self._command_s + self.stale_s

    def decide(self, now_s: float) -> Decision:
        if self._held:
            return Decision(p.Stop(), f"supervisor: {self._held}")
        if self._refusal:
            return Decision(p.Stop(), self._refusal)
        if self._command_s <= self._valid_after_s:
            return Decision(p.Stop(), "no command since the driver (re)connected")
        if now_s - self._command_s > self.stale_s:
            return Decision(p.Stop(), f"no command for {1000 * (now_s - self._command_s):.0f} ms (stale)")
        if self._command is None:
            return Decision(p.Stop(), self._stop_reason)
        return Decision(self._command, "")

    def _problem(self, frequency_hz: float, heading_rad: float, amplitude: float) -> str:
        values = {"frequency_hz": frequency_hz, "heading_rad": heading_rad, "amplitude": amplitude}
        for name, value in values.items():
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                return f"{name} = {value!r} is not a finite number"
            low, high = _LIMITS[name]
            if not low <= value <= high:
                return f"{name} = {value} outside the protocol's [{low}, {high}]"
        if frequency_hz > self.f_max_hz:
            return f"frequency_hz = {frequency_hz} above the driver's f_max_hz {self.f_max_hz}"
        if amplitude > self.amplitude_max:
            return f"amplitude = {amplitude} above the driver's amplitude_max {self.amplitude_max}"
        return ""
