"""SPEC section 7 as arithmetic: the phase accumulator, the rolling field and the coil mapping.

One reference for everything that must agree on what a driver synthesises:
the Python emulator computes its duties with it, `cellbot rig check` judges a
driver's FIELD_SAMPLE answers against it, and make_vectors writes the
synthesis golden vectors (config + command + tick count -> phase and duties)
from it. Pure numpy; no I/O.
"""

from __future__ import annotations

import math

import numpy as np

PHASE_BITS = 32
PHASE_MASK = (1 << PHASE_BITS) - 1
RADIANS_PER_COUNT = 2.0 * math.pi / (1 << PHASE_BITS)
COIL_AXIS = np.array([0, 0, 1, 1, 2, 2])  # coils +X -X +Y -Y +Z -Z drive axes x x y y z z
MIN_SYNTHESIS_RATE_HZ = 1000  # SPEC 7.3: slower drivers are not conforming
# SPEC 7.5: what a FIELD_SAMPLE duty may differ from this model by (fraction of full drive): an
# 8-bit PWM (1/255 per rounding, twice) and a 1024-step sine table of 7-bit magnitudes.
DUTY_TOLERANCE = 0.02


def phase_increment(frequency_hz: float, rate_hz: int) -> int:
    """Accumulator step per tick: round(f * 2^32 / R) mod 2^32, halves up (SPEC 7.3)."""
    return math.floor(frequency_hz * (1 << PHASE_BITS) / rate_hz + 0.5) & PHASE_MASK


def phase_after(start: int, increment: int, ticks: int) -> int:
    """The accumulator `ticks` ticks of `increment` after `start`."""
    return (start + increment * ticks) & PHASE_MASK


def rolling_field(phases, heading_rad: float, amplitude: float, chirality: int) -> np.ndarray:
    """B (k, 3) = A (c sin(phi) d + cos(phi) z), d = (cos heading, sin heading, 0), at accumulator values."""
    phi = np.asarray(phases, dtype=np.float64).reshape(-1) * RADIANS_PER_COUNT
    roll = chirality * np.sin(phi) * amplitude
    field = np.empty((len(phi), 3))
    field[:, 0] = roll * math.cos(heading_rad)
    field[:, 1] = roll * math.sin(heading_rad)
    field[:, 2] = np.cos(phi) * amplitude
    return field


def coil_duties(field, coil_gain, coil_sign) -> np.ndarray:
    """duty[i] = clamp(coil_sign[i] * coil_gain[i] * B[axis(i)], -1, 1) for fields (k, 3) (SPEC 7.4)."""
    scale = np.asarray(coil_sign, dtype=np.float64) * np.asarray(coil_gain, dtype=np.float64)
    return np.clip(
        np.take(np.asarray(field, dtype=np.float64).reshape(-1, 3), COIL_AXIS, axis=1) * scale, -1.0, 1.0
    )


def rolling_duties(config, phase: int, heading_rad: float, amplitude: float) -> np.ndarray:
    """The six duties a driver with `config` (SET_CONFIG fields) writes at accumulator `phase`."""
    field = rolling_field([phase], heading_rad, amplitude, config.chirality)
    return coil_duties(field, config.coil_gain, config.coil_sign)[0]


def static_duties(config, bx: float, by: float, bz: float) -> np.ndarray:
    return coil_duties([[bx, by, bz]], config.coil_gain, config.coil_sign)[0]


def ticks_taking_effect(
    before: int, after: int, ticks: int, old_increment: int, new_increment: int
) -> int | None:
    """How many of `ticks` ran the old increment, if `after` follows `before` phase-continuously.

    A command change between two samples `ticks` apart leaves after = before + k*old + (ticks-k)*new
    (mod 2^32) for one k in 0..ticks; None when no k fits (the accumulator jumped or ran at
    another rate).
    """
    rest = (after - before - new_increment * ticks) & PHASE_MASK
    step = (old_increment - new_increment) & PHASE_MASK
    return next((k for k in range(ticks + 1) if (k * step) & PHASE_MASK == rest), None)
