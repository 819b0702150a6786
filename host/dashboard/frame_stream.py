"""Camera frames made small enough for a browser: a downscaled view, a zoom on the cellbot, a mask preview.

Images go out as JPEG (cv2.imencode; a 2448 x 2048 frame downscaled to 640 px
wide is ~30 kB). The zoom is cut from the full-resolution frame around the
cellbot so the operator sees it at native detail however small the overview is.
The mask preview shows what a detector with the settings being tuned sees in that
window, and which blobs it would accept, before anything is changed on the rig.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..settings import DashboardSettings, VisionSettings
from ..settings_file import default_of
from ..vision.blobs import DarkBlobDetector

KIND_FULL, KIND_ZOOM, KIND_MASK = 0, 1, 2  # first byte of each binary WebSocket message


@dataclass(frozen=True)
class Window:
    """A square region of the sensor, clipped to the frame: top-left (x0, y0) and side, in px."""

    x0: int
    y0: int
    side: int

    @classmethod
    def around(cls, shape: tuple[int, int], center_px, side: int) -> Window:
        h, w = shape
        side = min(side, h, w)
        cx, cy = (w / 2, h / 2) if center_px is None else center_px
        x0 = int(np.clip(round(cx - side / 2), 0, w - side))
        y0 = int(np.clip(round(cy - side / 2), 0, h - side))
        return cls(x0, y0, side)

    def cut(self, pixels: np.ndarray) -> np.ndarray:
        return pixels[self.y0 : self.y0 + self.side, self.x0 : self.x0 + self.side]


class FrameEncoder:
    """encode(pixels, center_px) -> (overview JPEG, zoom JPEG, metadata for the page's overlays)."""

    def __init__(
        self,
        *,
        width_px: int = default_of(DashboardSettings, "stream_width_px"),
        jpeg_quality: int = default_of(DashboardSettings, "jpeg_quality"),
        zoom_px: int = default_of(DashboardSettings, "zoom_px"),
    ):
        self.width_px = width_px
        self.zoom_px = zoom_px
        self._params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]

    def encode(self, pixels: np.ndarray, center_px=None) -> tuple[bytes, bytes, dict]:
        h, w = pixels.shape
        scale = min(1.0, self.width_px / w)
        small = (
            pixels
            if scale == 1.0
            else cv2.resize(pixels, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)
        )
        window = Window.around(pixels.shape, center_px, self.zoom_px)
        meta = {
            "width_px": w,
            "height_px": h,
            "scale": scale,
            "zoom": {"x0": window.x0, "y0": window.y0, "side": window.side},
        }
        return self.jpeg(small), self.jpeg(window.cut(pixels)), meta

    def jpeg(self, image: np.ndarray) -> bytes:
        ok, data = cv2.imencode(".jpg", image, self._params)
        if not ok:
            raise ValueError(f"OpenCV could not encode a {image.shape} image as JPEG")
        return data.tobytes()


def mask_preview(pixels: np.ndarray, window: Window, detector: DarkBlobDetector) -> tuple[np.ndarray, list]:
    """The window's dark-pixel mask as the detector thresholds it (colour image: accepted blobs
    circled in green) and the accepted blobs (window px). With an automatic threshold the level
    follows this window's mean brightness, as it follows the tracking window's in the vision node."""
    gray = window.cut(pixels)
    preview = cv2.cvtColor(detector.mask(gray), cv2.COLOR_GRAY2BGR)
    blobs = detector.detect(gray)
    for blob in blobs:
        radius = max(3, int(round(np.sqrt(blob.area_px / np.pi))) + 2)
        cv2.circle(preview, (int(round(blob.x_px)), int(round(blob.y_px))), radius, (0, 200, 0), 1)
    return preview, blobs


def candidates(
    pixels: np.ndarray,
    detector: DarkBlobDetector,
    *,
    downscale: int = 4,
    local_mean_px: int = default_of(VisionSettings, "roi_px"),
) -> list[dict]:
    """Every plausible cellbot in the whole frame (sensor px), for the operator to pick one; each pixel
    over the mean of a tracking window (`local_mean_px`, [vision] roi_px) around it, as acquisition does."""
    k = max(1, downscale)
    small = (
        pixels
        if k == 1
        else cv2.resize(pixels, (pixels.shape[1] // k, pixels.shape[0] // k), interpolation=cv2.INTER_AREA)
    )
    coarse = detector.scaled_down(k, local_mean_px)  # the tracker's acquisition rule
    sx, sy = pixels.shape[1] / small.shape[1], pixels.shape[0] / small.shape[0]
    return [
        {
            "x_px": round((b.x_px + 0.5) * sx - 0.5, 1),
            "y_px": round((b.y_px + 0.5) * sy - 0.5, 1),
            "area_px": int(b.area_px * k * k),
            "quality": round(b.quality, 2),
        }
        for b in coarse.detect(small)
    ]
