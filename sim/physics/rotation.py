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
    """
    before = np.concatenate([previous_field[None, :], field[:-1]])
    (ax, ay, az), (bx, by, bz) = before.T, field.T
    axis = np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=1)
    sin_part = np.sqrt(np.einsum("ij,ij->i", axis, axis))
    angle = np.arctan2(sin_part, np.einsum("ij,ij->i", before, field))
    scale = np.divide(angle, sin_part, out=np.zeros_like(angle), where=sin_part > 0)
    rotation = axis * scale[:, None]
    starts = np.arange(0, len(field), samples_per_substep)
    counts = np.diff(np.append(starts, len(field)))
    summed = np.add.reduceat(rotation, starts, axis=0)
    magnitude = np.add.reduceat(np.sqrt(np.einsum("ij,ij->i", field, field)), starts) / counts
    return summed, magnitude


def rolling_heading_and_rate(rotation_rate_rad_s: np.ndarray, chirality: int):
    """Coil-frame rolling heading (n,) rad and frequency (n,) Hz for field rotation rates (n, 3) rad/s.

    A bot of chirality +1 rolls along unit(omega x z) = (omega_y, -omega_x)/|omega_xy|; -1 the opposite way.
    """
    wx, wy = rotation_rate_rad_s[:, 0], rotation_rate_rad_s[:, 1]
    frequency_hz = np.hypot(wx, wy) / (2.0 * np.pi)
    heading_rad = np.arctan2(-chirality * wx, chirality * wy)
    return heading_rad, frequency_hz
