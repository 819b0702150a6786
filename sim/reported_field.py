"""A stand-in for the firmware back end that follows a real coil driver (driver bring-up).

`cellbot up --rig LAB --sim-camera` drives the real board on the rig's serial port;
the simulated cellbot and camera have to follow the field that board makes. The link
publishes what the driver reports in STATUS (state, frequency, heading, amplitude) as
FirmwareStatus; `ReportedField` turns the newest report into coil duties of the
project's rolling-field convention, phase-continuous, at `rate_hz`, so the physics
moves the cellbot as that field would. The field is off unless the driver says ACTIVE.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from .backend import DriverBackend
from .physics.reference_field import reference_duties


class ReportedField(DriverBackend):
    """Duties of the field a driver last reported; `report(...)` from any thread."""

    def __init__(self, rate_hz: float = 1000.0):
        super().__init__()
        if not rate_hz > 0:
            raise ValueError(f"rate_hz is {rate_hz}; give a sample rate above 0")
        self.rate_hz = rate_hz
        self._lock = threading.Lock()
        self._field = (0.0, 0.0, 0.0)  # frequency_hz, heading_rad, amplitude; amplitude 0: off
        self._phase = 0.0  # turns

    def report(self, active: bool, frequency_hz: float, heading_rad: float, amplitude: float) -> None:
        values = (frequency_hz, heading_rad, amplitude)
        with self._lock:
            self._field = values if active and all(map(math.isfinite, values)) else (0.0, 0.0, 0.0)

    def write(self, data: bytes) -> None:
        """Nothing talks to this driver over a UART: the real one is on the rig's serial port."""

    def advance_to(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        self._check_forward(t_s)
        with self._lock:
            frequency_hz, heading_rad, amplitude = self._field
        start = math.floor(self._time_s * self.rate_hz) + 1
        times = np.arange(start, math.floor(t_s * self.rate_hz + 1e-9) + 1) / self.rate_hz
        if not len(times):
            return np.empty(0), np.empty((0, 6))
        turns = self._phase + frequency_hz * (times - self._time_s)
        self._phase = float(self._phase + frequency_hz * (t_s - self._time_s)) % 1.0
        self._time_s = float(t_s)
        return times, reference_duties(turns, 1.0, heading_rad, amplitude)

    def close(self) -> None:
        """Nothing to release."""
