"""Reference paths for tracking, traversed at a chosen constant speed.

A shape is first a dense polyline; `ArcLengthPath` re-parameterises it by arc length
so the reference moves at `speed_um_s` whatever the shape's own parameterisation
(the lemniscate's natural parameter runs fast through the centre and slow at the
lobes). Closed paths repeat lap after lap; open paths stop at their last point.
Positions are in um (stage frame), times in s.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

WAYPOINT_COLUMNS = ("x_um", "y_um")


class ArcLengthPath:
    """A polyline through `points_um` (n, 2), travelled at `speed_um_s` from its first point."""

    def __init__(self, points_um: np.ndarray, speed_um_s: float, *, closed: bool = False):
        points = np.asarray(points_um, dtype=float)
        if points.ndim != 2 or points.shape[1] != 2:
            raise ValueError(f"path points have shape {points.shape}; give an (n, 2) array of x_um, y_um")
        if not np.all(np.isfinite(points)):
            raise ValueError("path points contain a non-finite value")
        if not np.isfinite(speed_um_s) or speed_um_s <= 0:
            raise ValueError(f"speed_um_s = {speed_um_s!r}; it must be a positive speed in um/s")
        if closed and np.any(points[0] != points[-1]):
            points = np.vstack([points, points[:1]])
        steps = np.hypot(*np.diff(points, axis=0).T)
        keep = np.concatenate([[True], steps > 0])[: len(points)]  # repeated points add no length
        points, steps = points[keep], steps[steps > 0]
        if len(points) < 2:
            raise ValueError(f"a path needs at least two distinct points, got {len(points)}; add waypoints")
        self.points_um = points
        self.speed_um_s = float(speed_um_s)
        self.closed = closed
        self._arc_um = np.concatenate([[0.0], np.cumsum(steps)])
        self.length_um = float(self._arc_um[-1])

    @property
    def duration_s(self) -> float:
        """Time for one traversal (one lap of a closed path)."""
        return self.length_um / self.speed_um_s

    def position(self, t_s: np.ndarray | float) -> np.ndarray:
        """Reference position(s) at time(s) t_s: shape (..., 2); before time 0, the start."""
        arc = self.speed_um_s * np.maximum(np.asarray(t_s, dtype=float), 0.0)
        arc = np.mod(arc, self.length_um) if self.closed else np.clip(arc, 0.0, self.length_um)
        return np.stack([np.interp(arc, self._arc_um, self.points_um[:, i]) for i in range(2)], axis=-1)

    def at_arc(self, arc_um: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (n, 2) and unit tangents (n, 2) at arc lengths arc_um (n,): wrapped on a closed
        path, held at the ends of an open one (the tangent of the first or last segment)."""
        arc = np.asarray(arc_um, dtype=float)
        arc = np.mod(arc, self.length_um) if self.closed else np.clip(arc, 0.0, self.length_um)
        segment = np.clip(np.searchsorted(self._arc_um, arc, side="right") - 1, 0, len(self.points_um) - 2)
        steps = self.points_um[segment + 1] - self.points_um[segment]
        tangents = steps / np.hypot(*steps.T)[:, None]
        return self.points_um[segment] + tangents * (arc - self._arc_um[segment])[:, None], tangents

    def horizon(self, t_s: float, dt_s: float, steps: int) -> np.ndarray:
        """r_1..r_N for a controller at time t_s: positions at t_s + dt_s * (1..steps), shape (steps, 2)."""
        return self.position(t_s + dt_s * np.arange(1, steps + 1))

    def samples(self, dt_s: float, duration_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Times 0, dt_s, ... up to duration_s (default one traversal) and the positions there."""
        times = np.arange(0.0, (self.duration_s if duration_s is None else duration_s) + 0.5 * dt_s, dt_s)
        return times, self.position(times)


def lemniscate(
    half_width_um: float, speed_um_s: float, center_um=(0.0, 0.0), points: int = 2001
) -> ArcLengthPath:
    """Lemniscate of Bernoulli (the paper's reference): x = a cos s / (1 + sin^2 s),
    y = a sin s cos s / (1 + sin^2 s), a = half_width_um; starts at its right tip."""
    _check_size(half_width_um, "half_width_um")
    s = np.linspace(0.0, 2 * np.pi, points)
    scale = half_width_um / (1 + np.sin(s) ** 2)
    shape = np.column_stack([scale * np.cos(s), scale * np.sin(s) * np.cos(s)])
    return ArcLengthPath(shape + np.asarray(center_um, dtype=float), speed_um_s, closed=True)


def circle(radius_um: float, speed_um_s: float, center_um=(0.0, 0.0), points: int = 2001) -> ArcLengthPath:
    """Circle, counter-clockwise from angle 0."""
    _check_size(radius_um, "radius_um")
    s = np.linspace(0.0, 2 * np.pi, points)
    shape = radius_um * np.column_stack([np.cos(s), np.sin(s)])
    return ArcLengthPath(shape + np.asarray(center_um, dtype=float), speed_um_s, closed=True)


def line(start_um, end_um, speed_um_s: float) -> ArcLengthPath:
    """Straight segment from start_um to end_um, then holding at end_um."""
    return ArcLengthPath(np.array([start_um, end_um], dtype=float), speed_um_s)


def waypoints_from_csv(path: str | Path, speed_um_s: float, *, closed: bool = False) -> ArcLengthPath:
    """Polyline through the waypoints of a CSV file with header `x_um,y_um` (lines starting
    with # are comments)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read waypoints ({exc})") from None
    rows = [
        (number, line)
        for number, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not rows:
        raise ValueError(
            f"{path}: no waypoints; write a header line `x_um,y_um` and one `x,y` line per waypoint"
        )
    header_line, header = rows[0][0], [cell.strip() for cell in next(csv.reader([rows[0][1]]))]
    if tuple(header) != WAYPOINT_COLUMNS:
        raise ValueError(
            f"{path}, line {header_line}: header is {','.join(header)!r}; "
            f"it must be `x_um,y_um` (positions in um, stage frame)"
        )
    points = []
    for number, text_line in rows[1:]:
        cells = next(csv.reader([text_line]))
        if len(cells) != 2:
            raise ValueError(f"{path}, line {number}: {len(cells)} values; give two numbers `x_um,y_um`")
        try:
            point = [float(cell) for cell in cells]
        except ValueError:
            raise ValueError(
                f"{path}, line {number}: {text_line.strip()!r} is not two numbers `x_um,y_um`"
            ) from None
        if not np.all(np.isfinite(point)):
            raise ValueError(
                f"{path}, line {number}: {text_line.strip()!r} is not finite; give finite positions in um"
            )
        points.append(point)
    try:
        return ArcLengthPath(np.array(points).reshape(-1, 2), speed_um_s, closed=closed)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def _check_size(value: float, name: str) -> None:
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} = {value!r}; it must be a positive length in um")
