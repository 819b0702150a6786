"""The field command the controller emits, and its convention end to end.

Convention (one place, followed by every layer):
- The controller plans in the command vector u = f * [cos heading, sin heading],
  f in Hz, heading in rad, both in the COIL frame (x towards coil +X, y towards +Y).
- The firmware turns (f, heading, amplitude) into the rolling field
  B(t) = A * (chirality * sin(2 pi f t) * d + cos(2 pi f t) * z), d = (cos heading,
  sin heading, 0): the field rotates in the vertical plane through d.
- Which way the cellbot then moves in the STAGE frame (um, x right, y up) is not
  assumed: the learned gain matrix G (stage velocity = G u + disturbance) absorbs
  the rotation between coil and stage frames, the handedness of the camera-to-stage
  calibration, the rolling gain and the sign set by the rig's chirality. A model is
  therefore only valid for the rig, calibration and chirality it was learned with.
- f = |u| <= f_max (a disk); heading = atan2(u_y, u_x) in (-pi, pi].
- Field off (the safe command) is amplitude 0 and is sent as STOP: a rolling
  command with f = 0 and amplitude A > 0 is NOT off, it holds the static field A z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cellbot import protocol


@dataclass(frozen=True)
class FieldCommand:
    """A rolling-field command: frequency (Hz), heading in the coil frame (rad), amplitude (0..1)."""

    frequency_hz: float
    heading_rad: float
    amplitude: float

    @classmethod
    def from_control(cls, u: np.ndarray, amplitude: float) -> FieldCommand:
        """f = |u|, heading = atan2(u_y, u_x)."""
        ux, uy = float(u[0]), float(u[1])
        return cls(math.hypot(ux, uy), math.atan2(uy, ux), amplitude)

    @classmethod
    def field_off(cls) -> FieldCommand:
        return cls(0.0, 0.0, 0.0)

    @property
    def is_field_off(self) -> bool:
        return self.amplitude == 0.0

    @property
    def control(self) -> np.ndarray:
        """The command vector u = f [cos heading, sin heading] (zero when the field is off)."""
        if self.is_field_off:
            return np.zeros(2)
        return self.frequency_hz * np.array([math.cos(self.heading_rad), math.sin(self.heading_rad)])

    def to_message(self) -> protocol.Message:
        """The protocol message: STOP for field off, SET_ROLLING otherwise."""
        if self.is_field_off:
            return protocol.Stop()
        return protocol.SetRolling(
            frequency_hz=self.frequency_hz, heading_rad=self.heading_rad, amplitude=self.amplitude
        )
