"""The project's rolling-field convention, evaluated analytically: the reference for tests and benchmarks.

B(t) = A * (chirality * sin(2 pi f t) * d + cos(2 pi f t) * z), d = (cos heading, sin heading, 0);
coil duties with the default coil signs (+ coil +B_axis, - coil -B_axis).
"""

from __future__ import annotations

import numpy as np

from cellbot.sim.physics.coil_field import COIL_AXIS

DEFAULT_COIL_SIGN = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


def rolling_field(t_s, frequency_hz: float, heading_rad: float, amplitude: float = 1.0, chirality: int = 1):
    """B (k, 3) of the rolling field at times `t_s`."""
    phase = 2.0 * np.pi * frequency_hz * np.asarray(t_s, dtype=float)
    roll = chirality * amplitude * np.sin(phase)
    return np.stack(
        [roll * np.cos(heading_rad), roll * np.sin(heading_rad), amplitude * np.cos(phase)], axis=1
    )


def reference_duties(
    t_s, frequency_hz: float, heading_rad: float, amplitude: float = 1.0, chirality: int = 1
):
    """Duties (k, 6), coils +X -X +Y -Y +Z -Z, that drive the rolling field with default wiring."""
    return (
        rolling_field(t_s, frequency_hz, heading_rad, amplitude, chirality)[:, COIL_AXIS] * DEFAULT_COIL_SIGN
    )
