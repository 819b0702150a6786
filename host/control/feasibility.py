"""Can the cellbot follow a reference at its speed? Top speed per direction of travel, from the model.

The model predicts the stage velocity v(u) = G u + d(u) (mean) with a std s(u) per axis,
for commands u on the frequency disk |u| <= f_max. Travelling along a unit direction e
needs velocity along e and none across it. A controller can mix commands over time, so
the mean velocities it can hold are the convex hull of the single commands' velocities.
The top speed along e is therefore the largest a with the point (across = 0, along = a)
in the hull of the points (e_perp . v(u), e . v(u) - k sigma_e(u)) over a polar grid of
the disk, sigma_e(u) = the model's uncertainty of the mean velocity along e: each
command's speed is lowered by k sigma, so the figure holds with the model's confidence
(k = 2: about 98 % one-sided for a Gaussian). A direction that no mix of commands
reaches has top speed 0.

The model's std is that of one period's measured velocity: it has a floor, the
per-period noise (Brownian motion, detection), which averages out over a path and
does not lower what the cellbot can hold. Its uncertainty about the mean is the part
above that floor, sqrt(std^2 - floor^2), the floor being the smallest std over the disk
(where the training data is dense); a model without GP has a constant std, so its
top speeds are those of its mean.

A path at speed V is feasible when V <= margin * top speed along its tangent everywhere;
`check_path` says where it is not (arc length, direction, needed against available),
and `fastest_feasible_speed` is the highest such V. `check_schedule` gives both at once
with the path's length and the table's fastest direction: the one answer that `cellbot
track`, the controller node's job check and the dashboard all read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

K_SIGMA = 2.0  # top speeds are the model's mean less this many sigma
MARGIN = 0.8  # the fastest feasible speed is this fraction of the top speed along the path
DIRECTIONS = 72  # 5 degree steps
RADII = 12  # frequency rings of the disk grid (plus u = 0)
HEADINGS = 72  # command headings per ring
STEP_OUT_RADII = 40  # frequency steps of f_max / 40 along each heading, to find where the speed peaks
STEP_OUT_HEADINGS = 16


@dataclass(frozen=True)
class TopSpeeds:
    """Top speed (um/s) along each direction of travel angles_rad (stage frame), k_sigma below the mean,
    with commands on the disk |u| <= f_max_hz."""

    angles_rad: np.ndarray
    speeds_um_s: np.ndarray
    k_sigma: float
    f_max_hz: float

    def along(self, directions: np.ndarray) -> np.ndarray:
        """Top speed along unit or non-unit directions (n, 2), interpolated between the table's angles."""
        directions = np.asarray(directions, dtype=float)
        angles = np.mod(np.arctan2(directions[:, 1], directions[:, 0]), 2 * np.pi)
        table = np.append(self.speeds_um_s, self.speeds_um_s[0])
        grid = np.append(self.angles_rad, 2 * np.pi)
        return np.interp(angles, grid, table)

    @property
    def fastest_um_s(self) -> float:
        return float(self.speeds_um_s.max())

    @property
    def slowest_um_s(self) -> float:
        return float(self.speeds_um_s.min())

    @property
    def slowest_direction_deg(self) -> float:
        return float(np.degrees(self.angles_rad[int(np.argmin(self.speeds_um_s))]))


def top_speeds(
    model, f_max_hz: float, *, k_sigma: float = K_SIGMA, directions: int = DIRECTIONS
) -> TopSpeeds:
    """Top speed per direction of travel of `model` (gain_matrix, disturbance) on the disk |u| <= f_max_hz."""
    if not np.isfinite(f_max_hz) or f_max_hz <= 0:
        raise ValueError(f"f_max_hz = {f_max_hz!r}; it must be a positive frequency in Hz")
    if not np.isfinite(k_sigma) or k_sigma < 0:
        raise ValueError(f"k_sigma = {k_sigma!r}; it must be a non-negative number of standard deviations")
    radii = f_max_hz * np.arange(1, RADII + 1) / RADII
    headings = 2 * np.pi * np.arange(HEADINGS) / HEADINGS
    u = np.vstack(
        [
            [0.0, 0.0],
            (radii[:, None, None] * np.stack([np.cos(headings), np.sin(headings)], -1)[None]).reshape(-1, 2),
        ]
    )
    mean, std = model.disturbance(u)
    velocity = u @ np.asarray(model.gain_matrix, dtype=float).T + np.asarray(mean, dtype=float)
    std = np.asarray(std, dtype=float)
    std = np.sqrt(
        np.maximum(std**2 - std.min(axis=0) ** 2, 0.0)
    )  # uncertainty of the mean, noise floor removed
    angles = 2 * np.pi * np.arange(directions) / directions
    speeds = np.array([_top_speed_along(velocity, std, angle, k_sigma) for angle in angles])
    return TopSpeeds(angles, speeds, float(k_sigma), float(f_max_hz))


def step_out_hz(velocity_of, f_max_hz: float, *, headings: int = STEP_OUT_HEADINGS) -> float | None:
    """The frequency above which a model's velocity `velocity_of(u)` (n, 2) says the cellbot slows down
    (its magnet slips behind the field: step-out), or None when its speed rises all the way to f_max_hz:
    per command heading, the frequency at which the speed along that heading's direction of travel
    peaks; the median over the headings."""
    radii = f_max_hz * np.arange(STEP_OUT_RADII + 1) / STEP_OUT_RADII
    angles = 2 * np.pi * np.arange(headings) / headings
    u = (radii[None, :, None] * np.stack([np.cos(angles), np.sin(angles)], -1)[:, None, :]).reshape(-1, 2)
    velocity = np.asarray(velocity_of(u), dtype=float).reshape(headings, len(radii), 2)
    moved = velocity - velocity[:, :1]
    travel = moved[:, -1] / np.maximum(np.linalg.norm(moved[:, -1], axis=-1, keepdims=True), 1e-12)
    peak_hz = float(np.median(radii[np.argmax(np.einsum("hrk,hk->hr", moved, travel), axis=1)]))
    return None if peak_hz >= f_max_hz else peak_hz


def _top_speed_along(velocity: np.ndarray, std: np.ndarray, angle: float, k_sigma: float) -> float:
    e = np.array([math.cos(angle), math.sin(angle)])
    across = velocity @ np.array([-e[1], e[0]])
    along = velocity @ e - k_sigma * np.sqrt((std**2) @ (e**2))
    if across.min() > 0 or across.max() < 0:
        return 0.0  # every command drifts to the same side: no mix holds the direction
    try:
        hull = ConvexHull(np.column_stack([across, along]))
    except QhullError:  # all points on a line: the hull is that segment
        return max(0.0, float(along[np.argmin(np.abs(across))]))
    normal_along, offset = hull.equations[:, 1], hull.equations[:, 2]
    # Inside: normal . (0, a) + offset <= 0 for every facet; the upper facets bound a from above.
    upper = normal_along > 1e-12
    return max(0.0, float(np.min(-offset[upper] / normal_along[upper])))


@dataclass(frozen=True)
class Infeasibility:
    """The first stretch of a path its speed cannot hold."""

    start_arc_um: float
    end_arc_um: float
    direction_deg: float
    needed_um_s: float
    available_um_s: float
    fraction_of_path: float

    def message(self) -> str:
        return (
            f"the path needs {self.needed_um_s:.1f} um/s along {self.direction_deg:.0f} deg from "
            f"{self.start_arc_um:.0f} to {self.end_arc_um:.0f} um of arc, where the model's top speed is "
            f"{self.available_um_s:.1f} um/s ({100 * self.fraction_of_path:.0f} % of the path is too fast)"
        )


def tangents(points_um: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arc length at each segment's start, its length and its unit direction, of a polyline (n, 2)."""
    steps = np.diff(np.asarray(points_um, dtype=float), axis=0)
    lengths = np.hypot(*steps.T)
    keep = lengths > 0
    arc = np.concatenate([[0.0], np.cumsum(lengths)])[:-1]
    return arc[keep], lengths[keep], steps[keep] / lengths[keep, None]


def check_path(
    points_um: np.ndarray, speed_um_s: float, speeds: TopSpeeds, margin: float = 1.0
) -> Infeasibility | None:
    """None when `speed_um_s` is within `margin` of the top speed along the whole polyline, else where it is not."""
    arc, lengths, directions = tangents(points_um)
    available = margin * speeds.along(directions)
    short = speed_um_s > available
    if not short.any():
        return None
    first = int(np.argmax(short))
    after = np.flatnonzero(~short[first:])
    last = first + (int(after[0]) if len(after) else len(short) - first) - 1
    worst = first + int(np.argmin(available[first : last + 1]))
    d = directions[worst]
    return Infeasibility(
        float(arc[first]),
        float(arc[last] + lengths[last]),
        float(np.degrees(math.atan2(d[1], d[0])) % 360),
        float(speed_um_s),
        float(available[worst] / margin),
        float(lengths[short].sum() / lengths.sum()),
    )


def fastest_feasible_speed(points_um: np.ndarray, speeds: TopSpeeds, margin: float = MARGIN) -> float:
    """The highest constant speed (um/s) within `margin` of the top speed along the whole polyline."""
    if not 0 < margin <= 1:
        raise ValueError(f"margin = {margin!r}; it must be in (0, 1]")
    _, _, directions = tangents(points_um)
    return float(margin * speeds.along(directions).min())


@dataclass(frozen=True)
class Schedule:
    """A polyline at a speed against the model's top speeds: where it is too fast (None: feasible), the
    fastest feasible speed at `margin` (what --speed auto picks), and the table it was judged on."""

    speed_um_s: float
    length_um: float
    margin: float
    speeds: TopSpeeds
    problem: Infeasibility | None
    auto_speed_um_s: float

    @property
    def reachable(self) -> bool:
        """Some direction of travel reaches the speed at all (else no mix of commands ever does)."""
        return self.speed_um_s <= self.speeds.fastest_um_s

    def to_dict(self) -> dict:
        """JSON-ready (the dashboard's answer)."""
        problem = self.problem
        return {
            "feasible": problem is None,
            "speed_um_s": round(self.speed_um_s, 3),
            "length_um": round(self.length_um, 1),
            "margin": self.margin,
            "k_sigma": self.speeds.k_sigma,
            "f_max_hz": self.speeds.f_max_hz,
            "auto_speed_um_s": round(self.auto_speed_um_s, 3),
            "slowest_um_s": round(self.speeds.slowest_um_s, 3),
            "slowest_direction_deg": round(self.speeds.slowest_direction_deg, 1),
            "fastest_um_s": round(self.speeds.fastest_um_s, 3),
            "problem": None
            if problem is None
            else {
                "start_arc_um": round(problem.start_arc_um, 1),
                "end_arc_um": round(problem.end_arc_um, 1),
                "direction_deg": round(problem.direction_deg, 1),
                "needed_um_s": round(problem.needed_um_s, 3),
                "available_um_s": round(problem.available_um_s, 3),
                "fraction_of_path": round(problem.fraction_of_path, 3),
                "message": problem.message(),
            },
        }


def check_schedule(
    points_um: np.ndarray, speed_um_s: float, speeds: TopSpeeds, margin: float = MARGIN
) -> Schedule:
    """The polyline (n, 2) at `speed_um_s` judged against `speeds`: feasible at the top speed (margin 1, as
    check_path), and the fastest speed within `margin` of it."""
    _, lengths, _ = tangents(points_um)
    if not len(lengths):
        raise ValueError("the path has no length: give at least two distinct points")
    return Schedule(
        float(speed_um_s),
        float(lengths.sum()),
        float(margin),
        speeds,
        check_path(points_um, speed_um_s, speeds),
        fastest_feasible_speed(points_um, speeds, margin),
    )
