"""Which part of the sensor the camera sends next: a window around the cellbot once vision tracks it.

A full 2448 x 2048 frame is 5 MB, and moving it between processes costs milliseconds
(docs/bus.md), while the vision node searches only a window of [vision] roi_px around
the last position. So once a Detection says where the cellbot is, the camera (or the
simulator) sends only a window of [camera] track_window_px around it, placed on the
sensor by the frame's roi_x/roi_y, and a full frame
- every [camera] full_frame_every frames (the dashboard's overview, a look at the whole field),
- while vision has lost the cellbot (acquisition searches the whole field),
- when no detection came for the last STALE_FRAMES frames (vision is behind, or gone).
Pure: no camera, no bus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

STALE_FRAMES = 3  # frames sent without a new detection before the camera falls back to full frames


@dataclass(frozen=True)
class Region:
    """A rectangle of sensor pixels: top-left (x, y), width and height."""

    x: int
    y: int
    width: int
    height: int


class TrackingWindow:
    """next_region(bounds) -> the region to send of the image covering `bounds`; observe(detection) steers it."""

    def __init__(self, window_px: int, full_frame_every: int, stale_frames: int = STALE_FRAMES):
        if window_px < 16 or full_frame_every < 1 or stale_frames < 1:
            raise ValueError("need window_px >= 16, full_frame_every >= 1 and stale_frames >= 1")
        self.window_px = window_px
        self.full_frame_every = full_frame_every
        self.stale_frames = stale_frames
        self._centre: tuple[float, float] | None = None
        self._since_detection = 0  # frames sent since the newest detection came
        self._since_full = 0  # frames sent since the last full frame

    @classmethod
    def from_settings(cls, camera, vision) -> TrackingWindow | None:
        """From the rig file's [camera] and [vision] sections; None when track_window_px is 0 (always full)."""
        if not camera.track_window_px:
            return None
        if camera.track_window_px < vision.roi_px:
            raise ValueError(
                f"camera.track_window_px = {camera.track_window_px} is smaller than vision.roi_px = "
                f"{vision.roi_px}, the window vision searches; make it at least that (2 x roi_px "
                "leaves room for motion between frames), or 0 to send full frames"
            )
        return cls(camera.track_window_px, camera.full_frame_every)

    def observe(self, found: bool, x_px: float, y_px: float) -> None:
        """The newest detection (sensor px): windows follow it while found; a loss asks for full frames."""
        found = found and math.isfinite(x_px) and math.isfinite(y_px)
        self._centre = (x_px, y_px) if found else None
        self._since_detection = 0

    def next_region(self, bounds: Region) -> Region:
        """The part of `bounds` (the image at hand, in sensor px) to send now: `bounds` itself for a full frame."""
        full = (
            self._centre is None
            or self._since_detection >= self.stale_frames
            or self._since_full + 1 >= self.full_frame_every
        )
        self._since_detection += 1
        if full or self._centre is None:
            self._since_full = 0
            return bounds
        self._since_full += 1
        width, height = min(self.window_px, bounds.width), min(self.window_px, bounds.height)
        x = _clip(round(self._centre[0]) - width // 2, bounds.x, bounds.x + bounds.width - width)
        y = _clip(round(self._centre[1]) - height // 2, bounds.y, bounds.y + bounds.height - height)
        return Region(x, y, width, height)

    def cut(self, pixels, roi_x: int = 0, roi_y: int = 0):
        """(pixels, roi_x, roi_y) to send now of an image whose top-left is sensor (roi_x, roi_y): a view of it."""
        height, width = pixels.shape
        r = self.next_region(Region(roi_x, roi_y, width, height))
        x, y = r.x - roi_x, r.y - roi_y
        return pixels[y : y + r.height, x : x + r.width], r.x, r.y


def _clip(value: int, low: int, high: int) -> int:
    return max(low, min(value, high))
