"""Actuation calibration: the linear map from command to stage velocity.

Stage velocity v = G u + d, with u = f [cos heading, sin heading] and a constant
drift d, fitted by least squares. G is a full 2 x 2 matrix: the heading
convention of a rig (rotation), a mirrored axis (handedness) and unequal axis
gains are all learned, none assumed. G is read as

    G = Rot(rotation) @ diag(gain_x, gain_y) @ diag(1, handedness) (+ a small skew)

so `axis_gains` are G's column norms, `rotation_rad` the direction of its first
column and `handedness` the sign of its determinant. `a0_hat` is the paper's
effective rolling radius sqrt((gain_x^2 + gain_y^2) / 2) (velocity per Hz).
"""

from __future__ import annotations

import numpy as np

from ..errors import DataError


def check_frequencies(u: np.ndarray) -> None:
    """DataError unless the commands u (N, 2) hold at least two distinct nonzero frequencies."""
    frequencies = np.unique(np.round(np.hypot(u[:, 0], u[:, 1]), 6))
    if len(frequencies[frequencies > 0]) < 2:
        raise DataError(
            f"the data has {len(frequencies[frequencies > 0])} distinct nonzero command "
            "frequencies; record at least two (circular training sweeps 1..f_max Hz) so gain "
            "and frequency-dependent disturbance can be told apart"
        )


class ActuationCalibration:
    """Least-squares fit of v = gain_matrix @ u + drift."""

    def fit(self, u: np.ndarray, velocity: np.ndarray) -> ActuationCalibration:
        u = np.asarray(u, dtype=float)
        velocity = np.asarray(velocity, dtype=float)
        check_frequencies(u)
        design = np.column_stack([u, np.ones(len(u))])
        if np.linalg.matrix_rank(design) < 3:
            raise DataError("the commands do not span two directions; sweep the heading through a full turn")
        coefficients, *_ = np.linalg.lstsq(design, velocity, rcond=None)
        self.gain_matrix_ = coefficients[:2].T
        self.drift_ = coefficients[2]
        self.residual_std_ = np.std(velocity - design @ coefficients, axis=0, ddof=3)
        return self

    def predict(self, u: np.ndarray) -> np.ndarray:
        return np.asarray(u, dtype=float) @ self.gain_matrix_.T + self.drift_

    @property
    def axis_gains(self) -> np.ndarray:
        return np.linalg.norm(self.gain_matrix_, axis=0)

    @property
    def rotation_rad(self) -> float:
        return float(np.arctan2(self.gain_matrix_[1, 0], self.gain_matrix_[0, 0]))

    @property
    def handedness(self) -> int:
        return int(np.sign(np.linalg.det(self.gain_matrix_)))

    @property
    def a0_hat(self) -> float:
        return float(np.sqrt(np.mean(self.axis_gains**2)))

    def summary(self) -> dict:
        """The calibration as a JSON-able dict (degrees for people, radians for programs)."""
        return {
            "gain_matrix": self.gain_matrix_.tolist(),
            "drift": self.drift_.tolist(),
            "rotation_rad": self.rotation_rad,
            "rotation_deg": float(np.degrees(self.rotation_rad)),
            "handedness": self.handedness,
            "axis_gains": self.axis_gains.tolist(),
            "a0_hat": self.a0_hat,
            "residual_std": self.residual_std_.tolist(),
        }
