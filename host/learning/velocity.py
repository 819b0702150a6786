"""Velocity from tracked positions: Savitzky-Golay differentiation.

Finite differences of 10 fps positions are dominated by tracking noise; a local
polynomial fit (Savitzky-Golay) differentiates and low-pass filters in one step
and, being centred, adds no lag of its own (a backward difference over k frames
lags by k/2 frames, which the calibration would then mistake for a rotation).
Frames arrive at slightly irregular times, so each segment is resampled onto a
uniform grid for the filter and the derivative is read back at the frame times.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

from ..errors import DataError
from .dataset import Dataset


class SavitzkyGolayVelocity:
    """Estimate velocity from positions with a centred Savitzky-Golay derivative.

    window_s: length of the local fit; longer is smoother but blurs turns.
    polyorder: degree of the local polynomial (2 keeps constant acceleration).
    """

    def __init__(self, window_s: float = 1.0, polyorder: int = 2):
        if window_s <= 0 or polyorder < 1:
            raise DataError(f"window_s must be > 0 and polyorder >= 1 (got {window_s}, {polyorder})")
        self.window_s = window_s
        self.polyorder = polyorder

    def estimate(self, dataset: Dataset) -> np.ndarray:
        """(n, 2) velocity in the dataset's velocity unit, segment by segment."""
        velocity = np.empty_like(dataset.position)
        for seg in np.unique(dataset.segment):
            rows = np.flatnonzero(dataset.segment == seg)
            velocity[rows] = self._segment_velocity(dataset.time_s[rows], dataset.position[rows])
        return velocity

    def _segment_velocity(self, time_s: np.ndarray, position: np.ndarray) -> np.ndarray:
        if len(time_s) < 2 or np.any(np.diff(time_s) <= 0):
            raise DataError("time_s must increase within each segment and a segment needs >= 2 samples")
        step_s = float(np.median(np.diff(time_s)))
        grid = np.arange(time_s[0], time_s[-1] + step_s / 2, step_s)
        window = int(round(self.window_s / step_s)) | 1  # odd number of samples
        if window <= self.polyorder or len(grid) < window:
            raise DataError(
                f"a segment of {len(time_s)} samples at {step_s:.3g} s is too short for a "
                f"{self.window_s} s window of order {self.polyorder}; use a shorter window_s"
            )
        resampled = np.column_stack([np.interp(grid, time_s, position[:, axis]) for axis in range(2)])
        derivative = savgol_filter(
            resampled, window, self.polyorder, deriv=1, delta=step_s, axis=0, mode="interp"
        )
        return np.column_stack([np.interp(time_s, grid, derivative[:, axis]) for axis in range(2)])
