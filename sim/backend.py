"""What every firmware back end of the simulator shares (the Python emulator, the real ELF in simavr).

The interface (see sim/rig.py): `write(bytes)` into the driver's UART, `read()` what it sent,
`advance_to(t_s)` -> (times, duties) of the coil duties in that interval, `time_s`, `close()`.
"""

from __future__ import annotations


class DriverBackend:
    """The driver's outgoing bytes and its simulated time, kept the same way by every back end."""

    def __init__(self) -> None:
        self._out = bytearray()
        self._time_s = 0.0

    @property
    def time_s(self) -> float:
        """The driver's simulated time."""
        return self._time_s

    def read(self) -> bytes:
        """Bytes the driver has sent since the last read."""
        out, self._out = bytes(self._out), bytearray()
        return out

    def _check_forward(self, t_s: float) -> None:
        if not t_s >= self._time_s:
            raise ValueError(
                f"advance_to({t_s}) is before the driver's time {self._time_s}; time only moves forward"
            )
