"""Video of a session beside the data recording: the full frame and a crop that follows the cellbot.

Motion JPEG in AVI: OpenCV writes it with its own built-in encoder (no codec
library needed on the rig PC) and every player and video tool reads it. The
recorder's MCAP stays the data of record; these files are for people.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from .frame_stream import Window

FOURCC = cv2.VideoWriter.fourcc(*"MJPG")


class SessionVideo:
    """start(shape) opens `<stem>-full.avi` and `<stem>-crop.avi`; write(pixels, center_px) adds a frame."""

    def __init__(self, directory: str | Path, *, fps: float, crop_px: int):
        self.directory = Path(directory)
        self.fps = fps
        self.crop_px = crop_px
        self.files: list[Path] = []
        self.frames = 0
        self._full: cv2.VideoWriter | None = None
        self._crop: cv2.VideoWriter | None = None
        self._shape: tuple[int, int] | None = None

    @property
    def recording(self) -> bool:
        return self._full is not None

    def start(self, shape: tuple[int, int], stem: str | None = None) -> list[Path]:
        if self.recording:
            return self.files
        self.directory.mkdir(parents=True, exist_ok=True)
        stem = stem or time.strftime("session-%Y%m%d-%H%M%S")
        h, w = shape
        side = min(self.crop_px, h, w)
        self.files = [self.directory / f"{stem}-full.avi", self.directory / f"{stem}-crop.avi"]
        self._full = full = cv2.VideoWriter(str(self.files[0]), FOURCC, self.fps, (w, h), isColor=False)
        self._crop = crop = cv2.VideoWriter(str(self.files[1]), FOURCC, self.fps, (side, side), isColor=False)
        if not (full.isOpened() and crop.isOpened()):
            self.stop()
            raise OSError(
                f"OpenCV cannot write MJPG video in {self.directory} (check the folder is writable)"
            )
        self._shape, self.frames = (h, w), 0
        return self.files

    def write(self, pixels: np.ndarray, center_px=None) -> None:
        if self._full is None or self._crop is None:  # not recording
            return
        if pixels.shape != self._shape:  # a new camera ROI: the file's size is fixed, so skip
            return
        self._full.write(pixels)
        self._crop.write(
            np.ascontiguousarray(Window.around(pixels.shape, center_px, self.crop_px).cut(pixels))
        )
        self.frames += 1

    def stop(self) -> list[Path]:
        for writer in (self._full, self._crop):
            if writer is not None:
                writer.release()
        self._full = self._crop = None
        return self.files
