"""Workspace and keep-out zones as half-planes per stage, tightened by the predicted uncertainty.

Geometry in the stage frame (um). The cellbot's outline has radius `robot_radius_um` (from
the rig file), so every zone is grown by it. A keep-out circle or convex polygon is not a
convex set to stay out of, so at each stage it is replaced by one half-plane that lies
wholly outside it, chosen at the stage's predicted position p_bar_t (the previous plan's):
for a circle the tangent plane facing p_bar_t, for a polygon its face that p_bar_t is
farthest outside of. Staying in the half-plane implies staying out of the zone, so the
linearisation is conservative.

Chance constraints: the position at stage t is uncertain by the model's velocity std
propagated over the steps, sigma_t = dt sqrt(sum_{k<t} s_k^2) (s_k the larger axis std at
the planned control: the GP's uncertainty plus the per-period noise, Brownian motion
included, that it was fitted on). Each half-plane is moved inwards by z sigma_t with
z = Phi^-1(probability), so that it holds with that probability (95 % by default) at
every stage: a tube-style MPC.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from statistics import NormalDist

import numpy as np
import shapely


@dataclass(frozen=True)
class KeepOutCircle:
    center_um: tuple[float, float]
    radius_um: float


@dataclass(frozen=True)
class KeepOutPolygon:
    """A convex polygon, vertices in either order."""

    vertices_um: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class Workspace:
    """Where the cellbot may go: an optional rectangle, outside every keep-out zone."""

    bounds_um: tuple[float, float, float, float] | None = None  # x_min, y_min, x_max, y_max
    circles: tuple[KeepOutCircle, ...] = ()
    polygons: tuple[KeepOutPolygon, ...] = ()
    robot_radius_um: float = 0.0
    probability: float = 0.95
    _faces: list = field(default_factory=list, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not 0.5 <= self.probability < 1:
            raise ValueError(f"probability = {self.probability!r}; give a probability in [0.5, 1), e.g. 0.95")
        if not np.isfinite(self.robot_radius_um) or self.robot_radius_um < 0:
            raise ValueError(f"robot_radius_um = {self.robot_radius_um!r}; give a non-negative radius in um")
        if self.bounds_um is not None:
            x0, y0, x1, y1 = self.bounds_um
            if not (
                np.all(np.isfinite(self.bounds_um))
                and x1 - x0 > 2 * self.robot_radius_um
                and y1 - y0 > 2 * self.robot_radius_um
            ):
                raise ValueError(
                    f"workspace {self.bounds_um}: give finite x_min, y_min, x_max, y_max with room "
                    "for the cellbot"
                )
        for circle in self.circles:
            if not (
                np.all(np.isfinite(circle.center_um))
                and np.isfinite(circle.radius_um)
                and circle.radius_um > 0
            ):
                raise ValueError(
                    f"keep-out circle {circle}: give a finite centre and a positive radius in um"
                )
        for polygon in self.polygons:
            self._faces.append(_convex_faces(np.asarray(polygon.vertices_um, dtype=float)))

    @property
    def z(self) -> float:
        """Standard normal quantile of the probability."""
        return NormalDist().inv_cdf(self.probability)

    def clearance_um(self, points_um: np.ndarray) -> np.ndarray:
        """Signed gap (n,) from the cellbot's outline at points (n, 2) to the nearest wall or zone (< 0: inside)."""
        points = np.atleast_2d(np.asarray(points_um, dtype=float))
        gaps = [np.full(len(points), np.inf)]
        if self.bounds_um is not None:
            x0, y0, x1, y1 = self.bounds_um
            gaps.append(
                np.min([points[:, 0] - x0, x1 - points[:, 0], points[:, 1] - y0, y1 - points[:, 1]], axis=0)
            )
        for c in self.circles:
            gaps.append(np.hypot(*(points - c.center_um).T) - c.radius_um)
        if self.polygons:
            shapes = shapely.points(points)
            for polygon in self.polygons:
                zone = shapely.Polygon(polygon.vertices_um)
                gap = shapely.distance(shapes, zone)
                inside = shapely.contains(zone, shapes)
                gaps.append(np.where(inside, -shapely.distance(shapes, zone.exterior), gap))
        return np.min(gaps, axis=0) - self.robot_radius_um

    def half_planes(
        self, predicted_um: np.ndarray, sigma_um: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows (stage t, normal a, bound b) meaning a' p_t <= b, at predicted positions p_bar (N, 2) and
        position std sigma_t (N,): every zone as one half-plane per stage, tightened by z sigma_t."""
        predicted = np.asarray(predicted_um, dtype=float)
        n = len(predicted)
        margin = self.robot_radius_um + self.z * np.asarray(sigma_um, dtype=float)
        stages, normals, bounds = [np.zeros(0, int)], [np.zeros((0, 2))], [np.zeros(0)]
        if self.bounds_um is not None:
            x0, y0, x1, y1 = self.bounds_um
            walls = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
            stages.append(np.repeat(np.arange(n), 4))
            normals.append(np.tile(walls, (n, 1)))
            bounds.append((np.array([x1, -x0, y1, -y0])[None] - margin[:, None]).ravel())
        if self.circles:
            centers = np.array([c.center_um for c in self.circles], dtype=float)
            radii = np.array([c.radius_um for c in self.circles])
            away = predicted[:, None, :] - centers[None]  # (N, m, 2)
            length = np.hypot(away[..., 0], away[..., 1])[..., None]
            outward = np.where(length > 0, away / np.where(length > 0, length, 1.0), [1.0, 0.0])
            # outward' (p - c) >= r + margin  <=>  -outward' p <= -outward' c - r - margin
            stages.append(np.repeat(np.arange(n), len(centers)))
            normals.append(-outward.reshape(-1, 2))
            bounds.append(
                (-np.einsum("tmi,mi->tm", outward, centers) - radii[None] - margin[:, None]).ravel()
            )
        for face_normals, offsets in self._faces:
            j = np.argmax(
                predicted @ face_normals.T - offsets, axis=1
            )  # the face p_bar is farthest outside of
            stages.append(np.arange(n))
            normals.append(-face_normals[j])
            bounds.append(-offsets[j] - margin)
        return np.concatenate(stages), np.concatenate(normals), np.concatenate(bounds)


def _convex_faces(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals n_j and offsets d_j of a convex polygon: inside is n_j' p <= d_j for all j."""
    if vertices.ndim != 2 or vertices.shape[1] != 2 or len(vertices) < 3 or not np.all(np.isfinite(vertices)):
        raise ValueError(
            f"keep-out polygon {vertices.tolist()}: give at least 3 finite (x_um, y_um) vertices"
        )
    edges = np.roll(vertices, -1, axis=0) - vertices
    cross = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
    if not (np.all(cross > 0) or np.all(cross < 0)):
        raise ValueError(
            f"keep-out polygon {vertices.tolist()} is not convex (or has repeated vertices); "
            "split it into convex polygons"
        )
    sign = 1.0 if cross[0] > 0 else -1.0  # counter-clockwise: the outward normal is the edge turned clockwise
    normals = sign * np.column_stack([edges[:, 1], -edges[:, 0]])
    normals /= np.hypot(*normals.T)[:, None]
    return normals, np.einsum("ij,ij->i", normals, vertices)
