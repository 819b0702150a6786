"""Pixel -> stage coordinates: image (px, y down) to stage (um, x right, y up).

A similarity transform with an optional mirror, set in the rig file's
[calibration] section: stage_um = um_per_px * R(rotation) * F * (p_px - origin_px),
F = diag(1, -1) when flip_y (image y points down, stage y up). The command
frame is a third frame again, learned from data, never derived from this.
"""

from __future__ import annotations

import math

import numpy as np

from ..settings import CalibrationSettings
from ..settings_file import check_as, default_of


class PixelToStage:
    def __init__(
        self,
        *,
        um_per_px: float = default_of(CalibrationSettings, "um_per_px"),
        rotation_rad: float = math.radians(default_of(CalibrationSettings, "rotation_deg")),
        flip_y: bool = default_of(CalibrationSettings, "flip_y"),
        origin_px: tuple[float, float] = tuple(default_of(CalibrationSettings, "origin_px")),
    ):
        check_as(CalibrationSettings, um_per_px=um_per_px)  # the rig file's rule
        c, s = math.cos(rotation_rad), math.sin(rotation_rad)
        self.matrix = um_per_px * np.array([[c, -s], [s, c]]) @ np.diag([1.0, -1.0 if flip_y else 1.0])
        self.origin_px = np.asarray(origin_px, dtype=float)

    @classmethod
    def from_settings(cls, calibration) -> PixelToStage:
        """From the rig file's [calibration] section (cellbot.settings.CalibrationSettings)."""
        return cls(
            um_per_px=calibration.um_per_px,
            rotation_rad=math.radians(calibration.rotation_deg),
            flip_y=calibration.flip_y,
            origin_px=tuple(calibration.origin_px),
        )

    def transform(self, xy_px) -> np.ndarray:
        """Stage position(s) in um of pixel position(s) (..., 2)."""
        return (np.asarray(xy_px, dtype=float) - self.origin_px) @ self.matrix.T
