"""The operator's path: a named shape or one drawn with the mouse, played as reference points.

The controller node follows the newest ReferencePoint on the bus (it owns no
path), so tracking a path from the page means publishing the path's position
at every control period. A shape starts at the cellbot: a lemniscate is centred
on it, a circle passes through it; a drawn path is taken as drawn.
"""

from __future__ import annotations

import numpy as np

from ..control.references import ArcLengthPath, circle, lemniscate

SHAPES = ("lemniscate", "circle")


def shape_path(name: str, size_um: float, speed_um_s: float, start_um) -> ArcLengthPath:
    """Shape `name` of size `size_um` (lemniscate half width, circle radius) starting at `start_um`."""
    shapes = {"lemniscate": lemniscate, "circle": circle}
    if name not in shapes:
        raise ValueError(f"path {name!r} is not one of {', '.join(SHAPES)} (or draw one)")
    path = shapes[name](size_um, speed_um_s)
    start = np.asarray(start_um, dtype=float)
    return ArcLengthPath(path.points_um - path.points_um[0] + start, speed_um_s, closed=True)


class PathPlayer:
    """reference(now_s): where the path is now, or None when no path plays (open paths end)."""

    def __init__(self) -> None:
        self.path: ArcLengthPath | None = None
        self.name = ""
        self._start_s = 0.0

    def start(self, path: ArcLengthPath, now_s: float, name: str) -> None:
        self.path, self.name, self._start_s = path, name, now_s

    def stop(self) -> None:
        self.path, self.name = None, ""

    def reference(self, now_s: float) -> np.ndarray | None:
        if self.path is None:
            return None
        t_s = now_s - self._start_s
        if not self.path.closed and t_s > self.path.duration_s:
            self.stop()
            return None
        return self.path.position(t_s)

    def progress(self, now_s: float) -> dict | None:
        if self.path is None:
            return None
        t_s = now_s - self._start_s
        return {
            "name": self.name,
            "t_s": round(t_s, 1),
            "lap_s": round(self.path.duration_s, 1),
            "closed": self.path.closed,
        }
