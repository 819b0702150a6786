"""Field samples -> rotation rate of the field -> rolling heading and frequency.

The rotation vector between consecutive field samples is exact for any field
(not only a textbook rolling field): axis B0 x B1, angle atan2(|B0 x B1|, B0 . B1).
Only rotation about a horizontal axis rolls the bot; spin about z does not.
"""

from __future__ import annotations

import numpy as np


def rotation_per_substep(previous_field: np.ndarray, field: np.ndarray, samples_per_substep: int):
    """Summed rotation vector (n, 3) in rad and mean |B| (n,) per group of `samples_per_substep` samples.

    `previous_field` (3,) is the field just before `field` (M, 3); the last group may be shorter.
    Component rows (3, M) keep the arithmetic on contiguous arrays: a period is about 1000 samples,
    where numpy's cost is per call, not per element.
    """
    b = np.ascontiguousarray(np.asarray(field, dtype=float).T)
    a = np.empty_like(b)
    a[:, 0], a[:, 1:] = previous_field, b[:, :-1]
    axis = np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])
    sin_part = np.sqrt((axis * axis).sum(axis=0))
    angle = np.arctan2(sin_part, (a * b).sum(axis=0))
    axis *= angle / np.where(sin_part > 0, sin_part, 1.0)  # no axis (sin 0): no rotation
    starts = np.arange(0, b.shape[1], samples_per_substep)
    counts = np.diff(np.append(starts, b.shape[1]))
    summed = np.add.reduceat(axis, starts, axis=1).T
    magnitude = np.add.reduceat(np.sqrt((b * b).sum(axis=0)), starts) / counts
    return summed, magnitude


def rolling_heading_and_rate(rotation_rate_rad_s: np.ndarray, chirality: int):
    """Coil-frame rolling heading (n,) rad and frequency (n,) Hz for field rotation rates (n, 3) rad/s.

    A bot of chirality +1 rolls along unit(omega x z) = (omega_y, -omega_x)/|omega_xy|; -1 the opposite way.
    """
    wx, wy = rotation_rate_rad_s[:, 0], rotation_rate_rad_s[:, 1]
    frequency_hz = np.hypot(wx, wy) / (2.0 * np.pi)
    heading_rad = np.arctan2(-chirality * wx, chirality * wy)
    return heading_rad, frequency_hz
