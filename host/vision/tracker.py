"""Finds the cellbot in a stream of frames: acquire on the full frame, then track in a window.

Acquisition searches a frame `acquire_downscale` times smaller (a 2448 x 2048
frame is 5 MB; one pass of anything over it at full resolution already costs
the time budget), each pixel taken over the mean of the tracking window around
it, as tracking thresholds against its window's mean (DarkBlobDetector.scaled_down),
then refines the best few candidates at full resolution in a
tracking window around each and keeps the best. Tracking searches only the
window around the last position and takes the best blob within
`association_radius_px` of it (the closest one when none is that near),
preferring blobs that the window does not clip (a clipped one is searched
again in a window centred on it). Best, not closest: where two empty cells
overlap, their interiors make a faint dark lens, and a cellbot rolling over it
would otherwise leave the track behind on it. After `reacquire_after_frames` misses in a
row the full frame is searched again. When several objects pass for a cellbot,
the operator can `pick` one: the blob nearest the chosen pixel is tracked from
that frame on (acquisition still takes the best one after a loss). Positions are sensor pixels: a frame that
is itself a region of the sensor (roi_x, roi_y) is placed where it belongs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import cv2
import numpy as np

from ..settings import DetectorSettings, VisionSettings
from ..settings_file import check_as, default_of
from .blobs import Blob, DarkBlobDetector

REFINED_CANDIDATES = 3  # acquisition refines this many coarse candidates at full resolution


@dataclass(frozen=True)
class Track:
    found: bool
    x_px: float = math.nan
    y_px: float = math.nan
    quality: float = 0.0
    lost_frames: int = 0  # consecutive frames without the cellbot (0 when found)
    searched: str = "roi"  # "roi" (window around the last position), "full" (acquisition) or "pick"


class CellbotTracker:
    def __init__(
        self,
        detector: DarkBlobDetector,
        *,
        roi_px: int = default_of(VisionSettings, "roi_px"),
        association_radius_px: float = default_of(VisionSettings, "association_radius_px"),
        reacquire_after_frames: int = default_of(VisionSettings, "reacquire_after_frames"),
        acquire_downscale: int = default_of(VisionSettings, "acquire_downscale"),
    ):
        check_as(
            VisionSettings,
            roi_px=roi_px,
            association_radius_px=association_radius_px,
            reacquire_after_frames=reacquire_after_frames,
            acquire_downscale=acquire_downscale,
        )  # the rig file's rules
        self.detector = detector
        self.roi_px = roi_px
        self.association_radius_px = association_radius_px
        self.reacquire_after_frames = reacquire_after_frames
        self.acquire_downscale = acquire_downscale
        self._coarse = detector.scaled_down(acquire_downscale, local_mean_px=roi_px)
        self.last_xy: tuple[float, float] | None = None
        self.lost_frames = 0

    @classmethod
    def from_settings(cls, vision) -> CellbotTracker:
        """From the rig file's [vision] section (cellbot.settings.VisionSettings)."""
        detector = DarkBlobDetector(**{f.name: getattr(vision, f.name) for f in fields(DetectorSettings)})
        return cls(
            detector,
            roi_px=vision.roi_px,
            association_radius_px=vision.association_radius_px,
            reacquire_after_frames=vision.reacquire_after_frames,
            acquire_downscale=vision.acquire_downscale,
        )

    def reset(self) -> None:
        self.last_xy, self.lost_frames = None, 0

    def pick(
        self, pixels: np.ndarray, x_px: float, y_px: float, roi_x: int = 0, roi_y: int = 0
    ) -> Track | None:
        """Track the plausible blob nearest sensor (x_px, y_px) in this frame from now on; None (and
        tracking unchanged) when the tracking window around that pixel holds none."""
        if pixels.ndim != 2 or pixels.dtype != np.uint8:
            raise ValueError(f"expected a 2-D uint8 frame, got {pixels.dtype} of shape {pixels.shape}")
        if not (math.isfinite(x_px) and math.isfinite(y_px)):
            raise ValueError(f"pick at ({x_px}, {y_px}): give finite sensor pixel coordinates")
        hit = self._track(pixels, roi_x, roi_y, (x_px, y_px), nearest=True)
        if hit is None:
            return None
        self.last_xy, self.lost_frames = (hit.x_px, hit.y_px), 0
        return Track(True, hit.x_px, hit.y_px, hit.quality, 0, "pick")

    def update(self, pixels: np.ndarray, roi_x: int = 0, roi_y: int = 0) -> Track:
        """Find the cellbot in one frame (uint8, 2-D) whose top-left pixel is sensor (roi_x, roi_y)."""
        if pixels.ndim != 2 or pixels.dtype != np.uint8:
            raise ValueError(f"expected a 2-D uint8 frame, got {pixels.dtype} of shape {pixels.shape}")
        full_search = self.last_xy is None or self.lost_frames >= self.reacquire_after_frames
        if full_search:
            hit = self._acquire(pixels, roi_x, roi_y)
        else:
            hit = self._track(pixels, roi_x, roi_y, self.last_xy)
        searched = "full" if full_search else "roi"
        if hit is None:
            self.lost_frames += 1
            return Track(False, lost_frames=self.lost_frames, searched=searched)
        self.last_xy, self.lost_frames = (hit.x_px, hit.y_px), 0
        return Track(True, hit.x_px, hit.y_px, hit.quality, 0, searched)

    def _track(
        self, pixels, roi_x, roi_y, near_xy, recentre: bool = True, nearest: bool = False
    ) -> Blob | None:
        """The tracked blob in the window around `near_xy` (sensor px), in sensor px: unclipped first, then
        the best within the association radius, else (and always when `nearest`: a pick) the closest."""
        x0, y0, window = self._window(pixels, near_xy[0] - roi_x, near_xy[1] - roi_y)
        if window is None:
            return None
        blobs = self.detector.detect(window)
        if not blobs:
            return None
        fx, fy = near_xy[0] - roi_x - x0, near_xy[1] - roi_y - y0
        radius = -1.0 if nearest else self.association_radius_px

        def rank(b: Blob) -> tuple:
            distance = math.hypot(b.x_px - fx, b.y_px - fy)
            return (b.touches_border, distance > radius, -b.quality if distance <= radius else distance)

        best = min(blobs, key=rank)
        found = Blob(
            best.x_px + x0 + roi_x,
            best.y_px + y0 + roi_y,
            best.area_px,
            best.contrast,
            best.quality,
            best.touches_border,
        )
        if best.touches_border and recentre:
            return self._track(pixels, roi_x, roi_y, (found.x_px, found.y_px), False, nearest) or found
        return found

    def _acquire(self, pixels, roi_x, roi_y) -> Blob | None:
        k = self.acquire_downscale
        small = pixels
        if k > 1:
            h, w = pixels.shape
            small = cv2.resize(pixels, (max(w // k, 1), max(h // k, 1)), interpolation=cv2.INTER_LINEAR)
        candidates = self._coarse.detect(small)[:REFINED_CANDIDATES]
        sx, sy = pixels.shape[1] / small.shape[1], pixels.shape[0] / small.shape[0]
        refined = [
            self._track(
                pixels, roi_x, roi_y, ((c.x_px + 0.5) * sx - 0.5 + roi_x, (c.y_px + 0.5) * sy - 0.5 + roi_y)
            )
            for c in candidates
        ]
        found = [b for b in refined if b is not None]
        return max(found, key=lambda b: b.quality) if found else None

    def _window(self, pixels, cx, cy):
        """The tracking window around frame position (cx, cy), clipped to the frame: (x0, y0, view)."""
        h, w = pixels.shape
        half = self.roi_px // 2
        x0, y0 = max(int(round(cx)) - half, 0), max(int(round(cy)) - half, 0)
        x1, y1 = min(x0 + self.roi_px, w), min(y0 + self.roi_px, h)
        x0, y0 = max(x1 - self.roi_px, 0), max(y1 - self.roi_px, 0)
        if x1 - x0 < 3 or y1 - y0 < 3:
            return x0, y0, None
        return x0, y0, pixels[y0:y1, x0:x1]
