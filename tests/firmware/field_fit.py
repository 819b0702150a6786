"""Reconstruct the rotating field a rig makes from sampled coil duties, and fit it."""

from __future__ import annotations

import numpy as np

# The simulator's rig model (SPEC): B_axis = 0.5 * (w_plus * duty_plus + w_minus * duty_minus),
# default wiring +1 for + coils, -1 for - coils.
WIRING = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


def field_on_grid(times_s, duties, grid_s) -> np.ndarray:
    """(len(grid), 3) field with each duty sample held until the next one."""
    held = np.maximum(np.searchsorted(times_s, grid_s, side="right") - 1, 0)
    d = duties[held] * WIRING
    return 0.5 * np.stack([d[:, 0] + d[:, 1], d[:, 2] + d[:, 3], d[:, 4] + d[:, 5]], axis=1)


def rotation_angle(field: np.ndarray, heading_rad: float, chirality: int = 1) -> np.ndarray:
    """Unwrapped rotation angle phi of B = A (chirality sin(phi) d + cos(phi) z)."""
    d = np.array([np.cos(heading_rad), np.sin(heading_rad), 0.0])
    return np.unwrap(np.arctan2(chirality * field @ d, field[:, 2]))


def fit_rotation(field: np.ndarray, grid_s: np.ndarray, heading_hint_rad: float, chirality: int = 1):
    """(frequency_hz, heading_rad, amplitude) of a field rotating in a vertical plane."""
    horizontal = field[:, :2]
    _, _, vt = np.linalg.svd(horizontal, full_matrices=False)  # principal direction, not centred: B_h = A sin(phi) d
    heading = float(np.arctan2(vt[0, 1], vt[0, 0]))
    if np.cos(heading - heading_hint_rad) < 0:
        heading += np.pi
    phi = rotation_angle(field, heading, chirality)
    slope = np.polyfit(grid_s, phi, 1)[0]
    amplitude = float(np.median(np.linalg.norm(field, axis=1)))
    return slope / (2 * np.pi), heading, amplitude


def angle_difference(a: float, b: float) -> float:
    return float(np.angle(np.exp(1j * (a - b))))
