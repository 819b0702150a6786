"""Bright-field frames with a known cellbot position, for tests and benchmarks of the tracker.

Host code may not use the simulator's renderer (sim/ is reached only through
the bus), so this draws the same kind of scene with exact ground truth:
anti-aliased discs (area coverage by supersampling), a dark robot inside a
cell with a bright halo, fainter debris, uneven illumination and noise.
Pixel centres are at integer coordinates, as in the detector.
"""

from __future__ import annotations

import numpy as np


def disc_coverage(
    shape: tuple[int, int], cx: float, cy: float, radius: float, supersample: int = 8
) -> np.ndarray:
    """Fraction of each pixel inside the disc, float32 in 0..1 (computed only around the disc)."""
    h, w = shape
    cover = np.zeros(shape, np.float32)
    x0, x1 = max(int(cx - radius) - 1, 0), min(int(cx + radius) + 2, w)
    y0, y1 = max(int(cy - radius) - 1, 0), min(int(cy + radius) + 2, h)
    if x0 >= x1 or y0 >= y1:
        return cover
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    xs = (np.arange(x0, x1)[:, None] + offsets).ravel()
    ys = (np.arange(y0, y1)[:, None] + offsets).ravel()
    inside = (xs[None, :] - cx) ** 2 + (ys[:, None] - cy) ** 2 <= radius**2
    cover[y0:y1, x0:x1] = inside.reshape(y1 - y0, supersample, x1 - x0, supersample).mean(axis=(1, 3))
    return cover


def clean_disc(
    shape: tuple[int, int],
    cx: float,
    cy: float,
    radius: float,
    *,
    background: float = 200.0,
    level: float = 60.0,
) -> np.ndarray:
    """A dark anti-aliased disc on a flat background, uint8."""
    cover = disc_coverage(shape, cx, cy, radius)
    return np.round(background + (level - background) * cover).astype(np.uint8)


def microscope_frame(
    shape: tuple[int, int],
    robot_xy: tuple[float, float],
    *,
    robot_radius_px: float = 5.0,
    cell_radius_px: float = 23.0,
    debris: int = 40,
    noise: float = 3.0,
    seed: int = 0,
    obstacles_px: tuple[tuple[float, float, float], ...] = (),
) -> np.ndarray:
    """A bright-field frame (uint8): the robot (dark, -60 %) in a cell with a halo, debris (-25 % at most),
    empty cells, a brightness gradient and Gaussian noise. Debris and cells are placed by `seed` and
    kept clear of the robot's cell; `obstacles_px` adds empty cells (x, y, radius) where given."""
    rng = np.random.default_rng(seed)
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    image = 165.0 * (1.0 + 0.06 * (xx / w - 0.5) - 0.04 * (yy / h - 0.5))
    rx, ry = robot_xy
    cells = [(rx - 1.5 * robot_radius_px, ry + robot_radius_px)]
    while len(cells) < 4:
        c = (rng.uniform(0, w), rng.uniform(0, h))
        if np.hypot(c[0] - rx, c[1] - ry) > 4 * cell_radius_px:
            cells.append(c)
    for cx, cy, radius in [(x, y, cell_radius_px) for x, y in cells] + list(obstacles_px):
        ring = disc_coverage(shape, cx, cy, radius + 2.5) - disc_coverage(shape, cx, cy, radius)
        image *= 1.0 + 0.3 * ring - 0.12 * disc_coverage(shape, cx, cy, radius)
    for _ in range(debris):
        dx, dy = rng.uniform(0, w), rng.uniform(0, h)
        if np.hypot(dx - rx, dy - ry) > 2 * cell_radius_px:
            radius = rng.uniform(0.3, 1.0) * robot_radius_px * 0.7
            image *= 1.0 - rng.uniform(0.3, 1.0) * 0.25 * disc_coverage(shape, dx, dy, radius)
    image *= 1.0 - 0.6 * disc_coverage(shape, rx, ry, robot_radius_px)
    image += rng.normal(0.0, noise, shape).astype(np.float32)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)
