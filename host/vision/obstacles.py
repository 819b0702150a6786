"""Obstacles in a bright-field frame: the other cells and debris the cellbot must steer around.

A cell in bright field is a disc darker than the background, ringed by a bright
halo; debris is a darker speck. The frame is divided by its own background (a
median over four largest obstacle radii, where obstacles are a small share,
computed on a smaller copy since it varies slowly: uneven illumination and
vignetting cancel), and every pixel darker than it by more than `contrast` is
marked. The halos keep touching cells' interiors apart. Each marked region whose
equivalent radius plus the halo (`halo_um`) is of obstacle size becomes a circle:
centre at the region's centroid, radius that of its area plus the halo, so a cell
comes out at its outer edge. Debris above the smallest size is reported too (the
safe side). The region holding the tracked cellbot is left out. The frame is
searched at 1/`downscale` of its size (a full lab frame is 5 MB); positions and
radii go to stage um through the calibration (a similarity: one scale).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..settings import ObstacleSettings
from ..settings_file import default_of, validate
from .calibration import PixelToStage

BACKGROUND_SHRINK = 4  # the background is estimated on a frame this many times smaller again


@dataclass(frozen=True)
class SeenObstacle:
    """A circle the cellbot keeps out of, stage frame (um): an obstacle file's `x_um,y_um,radius_um` row."""

    x_um: float
    y_um: float
    radius_um: float


class ObstacleFinder:
    """Finds obstacle circles in whole frames ([obstacles] settings of the rig file)."""

    def __init__(
        self,
        calibration: PixelToStage,
        *,
        min_radius_um: float = default_of(ObstacleSettings, "min_radius_um"),
        max_radius_um: float = default_of(ObstacleSettings, "max_radius_um"),
        contrast: float = default_of(ObstacleSettings, "contrast"),
        halo_um: float = default_of(ObstacleSettings, "halo_um"),
        downscale: int = default_of(ObstacleSettings, "downscale"),
    ):
        validate(
            ObstacleSettings(min_radius_um, max_radius_um, contrast, halo_um, downscale)
        )  # the rig file's rules
        self.calibration = calibration
        self.min_radius_um, self.max_radius_um = min_radius_um, max_radius_um
        self.contrast, self.halo_um, self.downscale = contrast, halo_um, downscale
        self.um_per_px = float(math.sqrt(abs(np.linalg.det(calibration.matrix))))

    @classmethod
    def from_settings(cls, obstacles: ObstacleSettings, calibration: PixelToStage) -> ObstacleFinder:
        return cls(
            calibration,
            min_radius_um=obstacles.min_radius_um,
            max_radius_um=obstacles.max_radius_um,
            contrast=obstacles.contrast,
            halo_um=obstacles.halo_um,
            downscale=obstacles.downscale,
        )

    def find(
        self,
        pixels: np.ndarray,
        *,
        cellbot_um=None,
        cellbot_radius_um: float = 0.0,
        roi_x: int = 0,
        roi_y: int = 0,
    ) -> list[SeenObstacle]:
        """Obstacle circles in a frame (uint8, 2-D; its top-left pixel is sensor (roi_x, roi_y)), largest
        first; none centred within cellbot_radius_um of `cellbot_um` (the tracked cellbot's stage position;
        None: none left out)."""
        if pixels.ndim != 2 or pixels.dtype != np.uint8:
            raise ValueError(f"expected a 2-D uint8 frame, got {pixels.dtype} of shape {pixels.shape}")
        k = self.downscale
        h, w = pixels.shape[0] // k, pixels.shape[1] // k
        if min(h, w) < 3:
            return []
        small = pixels if k == 1 else cv2.resize(pixels, (w, h), interpolation=cv2.INTER_AREA)
        px_um = self.um_per_px * k
        ratio = cv2.GaussianBlur(small.astype(np.float32), (0, 0), 1.0) / self._background(small, px_um)
        marked = (ratio < 1.0 - self.contrast).astype(np.uint8) * 255
        contours, _ = cv2.findContours(marked, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        found = []
        for contour in contours:
            moments = cv2.moments(contour)
            if moments["m00"] <= 0:
                continue
            radius_um = math.sqrt(moments["m00"] / math.pi) * px_um + self.halo_um
            if not self.min_radius_um <= radius_um <= self.max_radius_um:
                continue
            center = (np.array([moments["m10"], moments["m01"]]) / moments["m00"] + 0.5) * k - 0.5
            x_um, y_um = self.calibration.transform(center + (roi_x, roi_y))
            if (
                cellbot_um is not None
                and math.hypot(x_um - cellbot_um[0], y_um - cellbot_um[1]) <= cellbot_radius_um
            ):
                continue
            found.append(SeenObstacle(float(x_um), float(y_um), float(radius_um)))
        return sorted(found, key=lambda o: -o.radius_um)

    def _background(self, image: np.ndarray, px_um: float) -> np.ndarray:
        """The frame's level without its obstacles (float32, never below 1)."""
        h, w = image.shape
        coarse = cv2.resize(
            image,
            (max(w // BACKGROUND_SHRINK, 1), max(h // BACKGROUND_SHRINK, 1)),
            interpolation=cv2.INTER_AREA,
        )
        side = 2 * int(math.ceil(2 * self.max_radius_um / px_um / BACKGROUND_SHRINK)) + 1
        side = min(side, 2 * (min(coarse.shape) // 2) - 1) if min(coarse.shape) > 2 else 1
        level = cv2.medianBlur(coarse, side) if side > 1 else coarse
        level = cv2.GaussianBlur(level.astype(np.float32), (0, 0), max(side / 4, 0.5))
        return np.maximum(cv2.resize(level, (w, h), interpolation=cv2.INTER_LINEAR), 1.0)
