"""A small stand-in for cellbot.learning.model.CellbotModel: affine disturbance, known exactly."""

from __future__ import annotations

import numpy as np


class AffineModel:
    """Stage velocity = gain_matrix u + (slope u + offset); records the controls it was asked about."""

    def __init__(self, gain_matrix, slope=np.zeros((2, 2)), offset=np.zeros(2), *, rig="testrig",
                 velocity_unit="um/s", f_max_hz=5.0):
        self.gain_matrix = np.asarray(gain_matrix, dtype=float)
        self.slope = np.asarray(slope, dtype=float)
        self.offset = np.asarray(offset, dtype=float)
        self.rig = rig
        self.velocity_unit = velocity_unit
        self.f_max_hz = f_max_hz
        self.calls: list[np.ndarray] = []

    def disturbance(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = np.asarray(u, dtype=float)
        self.calls.append(u.copy())
        return u @ self.slope.T + self.offset, np.full(u.shape, 0.1)

    def velocity(self, u: np.ndarray) -> np.ndarray:
        """The true velocity of the plant this model describes exactly."""
        return self.gain_matrix @ u + self.slope @ u + self.offset


# A gain with rotation (about 95 degrees, as the lab data shows), unequal axes and a flip.
LAB_LIKE_GAIN = np.array([[-1.2, -14.0], [-12.5, 0.8]])
