"""Dark blobs in a bright-field image: the cellbot is a small dark particle.

One pass of threshold + external contours (stack.md: far cheaper than
connected components on OpenCV 5), then per plausible contour a sub-pixel
centroid weighted by how far each pixel is below the threshold (weights fall
to zero at the threshold, so the centroid moves smoothly with the blob instead
of jumping by whole pixels as a binary centroid does), and a quality score.
Coordinates: pixel centres at integer positions (OpenCV's convention), x right,
y down, relative to the image given.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..settings import DetectorSettings
from ..settings_file import default_of, validate


@dataclass(frozen=True)
class Blob:
    x_px: float
    y_px: float
    area_px: int
    contrast: float  # (background - blob mean) / background
    quality: float  # 0..1: depth below the threshold x roundness, halved when clipped by the border
    touches_border: bool  # clipped by the image edge: its centroid is biased


class DarkBlobDetector:
    """Finds dark blobs of plausible area; `detect` returns every candidate, best first.

    threshold: gray level at or below which a pixel is dark; 0 picks it per image
    as (1 - dark_contrast) x the image's mean brightness (a robot is a few
    percent of any window, so the mean is the background). blur_px: Gaussian
    kernel side applied first (odd; 0 or 1 for none).
    """

    def __init__(
        self,
        *,
        threshold: int = default_of(DetectorSettings, "threshold"),
        dark_contrast: float = default_of(DetectorSettings, "dark_contrast"),
        blur_px: int = default_of(DetectorSettings, "blur_px"),
        min_area_px: int = default_of(DetectorSettings, "min_area_px"),
        max_area_px: int = default_of(DetectorSettings, "max_area_px"),
    ):
        validate(
            DetectorSettings(threshold, dark_contrast, blur_px, min_area_px, max_area_px)
        )  # [vision]'s rules
        self.threshold = threshold
        self.dark_contrast = dark_contrast
        self.blur_px = blur_px
        self.min_area_px: float = min_area_px  # float: a scaled-down copy (scaled_down) holds fractions
        self.max_area_px: float = max_area_px
        self.local_mean_px: int | None = None  # a scaled-down copy's flattening square (scaled_down)

    def scaled_down(self, k: int, local_mean_px: int | None = None) -> DarkBlobDetector:
        """This detector for an image k times smaller on each side (acquisition's coarse pass): no blur,
        areas scaled, with room for the blur and the resize smearing a small blob. With `local_mean_px`
        (the side of a full-resolution square, a tracking window's) and an automatic threshold, each pixel
        is first divided by the mean of that square around it: a whole frame's mean is no background
        where a lamp's gradient or vignetting darkens a corner until its noise outranks the cellbot."""
        coarse = copy.copy(self)
        coarse.blur_px = 0
        coarse.local_mean_px = None if local_mean_px is None else max(local_mean_px // k, 3)
        coarse.min_area_px = max(self.min_area_px / k**2 / 4, 0.5)
        coarse.max_area_px = self.max_area_px / k**2 * 2
        return coarse

    def mask(self, gray: np.ndarray) -> np.ndarray:
        """The dark-pixel mask (uint8, 255 = dark) of `gray` as `detect` thresholds it, before any area rule."""
        return self._threshold(gray)[3]

    def _threshold(self, gray: np.ndarray) -> tuple[np.ndarray, float, float, np.ndarray]:
        """(smoothed image, background level, threshold level, dark mask): the one threshold rule."""
        if gray.ndim != 2 or gray.dtype != np.uint8:
            raise ValueError(f"expected a 2-D uint8 image, got {gray.dtype} of shape {gray.shape}")
        smooth = cv2.GaussianBlur(gray, (self.blur_px, self.blur_px), 0) if self.blur_px > 1 else gray
        if self.local_mean_px and not self.threshold:  # relative to the local brightness (scaled_down)
            side = self.local_mean_px
            smooth = cv2.divide(smooth, cv2.blur(smooth, (side, side)), scale=max(cv2.mean(smooth)[0], 1.0))
        background = max(cv2.mean(smooth)[0], 1.0)
        level = float(self.threshold) if self.threshold else background * (1.0 - self.dark_contrast)
        _, mask = cv2.threshold(smooth, level, 255, cv2.THRESH_BINARY_INV)
        return smooth, background, level, mask

    def detect(self, gray: np.ndarray) -> list[Blob]:
        """All dark blobs of plausible area in `gray` (uint8, 2-D), highest quality first."""
        smooth, background, level, mask = self._threshold(gray)
        depth_at_threshold = max(background - level, 1.0) / background
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        height, width = gray.shape
        blobs = []
        for contour in contours:
            x, y, w, h = cv2.boundingRect(contour)
            if w * h < self.min_area_px:
                continue
            blob_mask = np.zeros((h, w), np.uint8)
            cv2.drawContours(blob_mask, [contour], -1, 255, cv2.FILLED, offset=(-x, -y))
            blob_mask &= mask[y : y + h, x : x + w]  # holes are not robot
            area = cv2.countNonZero(blob_mask)
            if not self.min_area_px <= area <= self.max_area_px:
                continue
            patch = smooth[y : y + h, x : x + w]
            weights = np.where(blob_mask > 0, np.maximum(level - patch.astype(np.float32), 0.0), 0.0)
            total = float(weights.sum())  # not cv2.moments: it reads an (n, 2) array as a polygon
            if total <= 0:
                continue
            contrast = (background - cv2.mean(patch, blob_mask)[0]) / background
            _, radius = cv2.minEnclosingCircle(contour)
            roundness = min(1.0, area / (math.pi * (radius + 0.5) ** 2))
            touches = x == 0 or y == 0 or x + w == width or y + h == height
            quality = min(1.0, contrast / (2.0 * depth_at_threshold)) * roundness * (0.5 if touches else 1.0)
            cx = x + float(weights.sum(axis=0) @ np.arange(w)) / total
            cy = y + float(weights.sum(axis=1) @ np.arange(h)) / total
            blobs.append(Blob(cx, cy, area, contrast, quality, touches))
        blobs.sort(key=lambda b: -b.quality)
        return blobs
