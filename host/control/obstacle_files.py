"""Obstacle files: circles as CSV `x_um,y_um,radius_um`, or TOML with circles and convex polygons.

TOML form (stage frame, um):

    [[circle]]
    x_um = 40.0
    y_um = -10.0
    radius_um = 8.0

    [[polygon]]
    vertices_um = [[0.0, 30.0], [20.0, 30.0], [10.0, 45.0]]

Every error names the file, the line or entry, and the fix, on one line. `keep_out_circles`
checks circles that come as rows (x_um, y_um, radius_um) from elsewhere by the same rule.
"""

from __future__ import annotations

import csv
import math
import tomllib
from pathlib import Path
from typing import Any

from .constraints import KeepOutCircle, KeepOutPolygon

CIRCLE_COLUMNS = ("x_um", "y_um", "radius_um")


def load_obstacles(path: str | Path) -> tuple[tuple[KeepOutCircle, ...], tuple[KeepOutPolygon, ...]]:
    """The keep-out circles and polygons of an obstacle file (.csv or .toml); ValueError with one line on a bad file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read obstacles ({exc})") from None
    if path.suffix.lower() == ".toml":
        return _from_toml(text, path)
    return _circles_from_csv(text, path), ()


def _circles_from_csv(text: str, path: Path) -> tuple[KeepOutCircle, ...]:
    rows = [
        (number, line)
        for number, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not rows:
        raise ValueError(
            f"{path}: no obstacles; write a header line `x_um,y_um,radius_um` and one line per circle"
        )
    header = tuple(cell.strip() for cell in next(csv.reader([rows[0][1]])))
    if header != CIRCLE_COLUMNS:
        missing = [c for c in CIRCLE_COLUMNS if c not in header]
        raise ValueError(
            f"{path}, line {rows[0][0]}: header is {','.join(header)!r}"
            + (f", missing {', '.join(missing)}" if missing else "")
            + "; it must be `x_um,y_um,radius_um`"
        )
    circles = []
    for number, line in rows[1:]:
        cells = next(csv.reader([line]))
        if len(cells) != 3:
            raise ValueError(
                f"{path}, line {number}: {len(cells)} values; give three numbers `x_um,y_um,radius_um`"
            )
        try:
            x, y, radius = (float(cell) for cell in cells)
        except ValueError:
            raise ValueError(f"{path}, line {number}: {line.strip()!r} is not three numbers") from None
        circles.append(_circle(x, y, radius, f"{path}, line {number}"))
    return tuple(circles)


def _from_toml(text: str, path: Path) -> tuple[tuple[KeepOutCircle, ...], tuple[KeepOutPolygon, ...]]:
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML ({exc}); fix the syntax there") from None
    unknown = sorted(set(table) - {"circle", "polygon"})
    if unknown:
        raise ValueError(
            f"{path}: unknown key(s) {', '.join(unknown)}; an obstacle file has [[circle]] and [[polygon]]"
        )
    circles = []
    for i, entry in enumerate(table.get("circle", [])):
        where = f"{path}, circle {i + 1}"
        if not isinstance(entry, dict) or set(entry) != set(CIRCLE_COLUMNS):
            raise ValueError(f"{where}: give exactly x_um, y_um and radius_um")
        try:
            circles.append(
                _circle(float(entry["x_um"]), float(entry["y_um"]), float(entry["radius_um"]), where)
            )
        except (TypeError, ValueError) as exc:
            raise ValueError(
                str(exc) if str(exc).startswith(where) else f"{where}: x_um, y_um, radius_um must be numbers"
            ) from None
    polygons = []
    for i, entry in enumerate(table.get("polygon", [])):
        where = f"{path}, polygon {i + 1}"
        vertices: Any = entry.get("vertices_um") if isinstance(entry, dict) else None
        try:
            points = tuple((float(x), float(y)) for x, y in vertices)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: vertices_um must be a list of [x_um, y_um] pairs") from None
        if len(points) < 3 or not all(math.isfinite(v) for p in points for v in p):
            raise ValueError(f"{where}: give at least 3 finite vertices [x_um, y_um]")
        polygons.append(KeepOutPolygon(points))
    if not circles and not polygons:
        raise ValueError(f"{path}: no obstacles; add [[circle]] or [[polygon]] entries")
    return tuple(circles), tuple(polygons)


def keep_out_circles(rows, where: str = "keep-out zone") -> tuple[KeepOutCircle, ...]:
    """Circles from (x_um, y_um, radius_um) rows, from any source (the dashboard's zones, a job); ValueError
    with one line naming the bad row."""
    circles = []
    for i, row in enumerate(rows):
        try:
            x, y, radius = (float(v) for v in row)
        except (TypeError, ValueError):
            raise ValueError(
                f"{where} {i + 1}: {row!r} is not three numbers (x_um, y_um, radius_um)"
            ) from None
        circles.append(_circle(x, y, radius, f"{where} {i + 1}"))
    return tuple(circles)


def _circle(x: float, y: float, radius: float, where: str) -> KeepOutCircle:
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(radius)):
        raise ValueError(
            f"{where}: ({x}, {y}, {radius}) is not finite; give finite positions and radius in um"
        )
    if radius <= 0:
        raise ValueError(f"{where}: radius_um = {radius:g}; give a positive radius in um")
    return KeepOutCircle((x, y), radius)
