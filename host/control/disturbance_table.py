"""The model's disturbance mean and its Jacobian, tabulated over the frequency square and interpolated.

Evaluating the GP along the horizon costs one kernel row per bin for every control the
sequential QPs try (and two more per control for a finite-difference Jacobian): 5-40 ms
a step with a few hundred bins. The model is fixed between set_model calls, so its mean
is sampled once on a regular grid over [-f_max, f_max]^2, the Jacobian taken from the
grid by central differences (np.gradient), and both are interpolated bilinearly at the
controls a step asks about: a few microseconds, whatever the model. The interpolation
error is of order (grid step / GP length scale)^2 of the disturbance's size; the default
step, f_max / 32, is a fifth of the GP's smallest allowed length scale.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

DEFAULT_POINTS = 65  # per axis: grid step f_max / 32


class DisturbanceTable:
    """mean(u) and jacobian(u) of `mean_of`, sampled on a `points` x `points` grid over |u_x|, |u_y| <= f_max_hz.

    Controls outside the square get the value at its edge (the frequency disk lies inside it)."""

    def __init__(
        self, mean_of: Callable[[np.ndarray], np.ndarray], f_max_hz: float, points: int = DEFAULT_POINTS
    ):
        if points < 3:
            raise ValueError(f"points = {points!r}; a table needs at least 3 per axis")
        axis = np.linspace(-f_max_hz, f_max_hz, points)
        grid = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1)
        mean = np.asarray(mean_of(grid.reshape(-1, 2)), dtype=float).reshape(points, points, 2)
        along_x = np.asarray(np.gradient(mean, axis, axis=0))
        along_y = np.asarray(np.gradient(mean, axis, axis=1))
        # Per node, one row: mean_x, mean_y, then the Jacobian d mean_i / d u_j row by row.
        self._values = np.concatenate(
            [mean, along_x[..., :1], along_y[..., :1], along_x[..., 1:], along_y[..., 1:]], axis=-1
        ).reshape(-1, 6)
        self.f_max_hz = float(f_max_hz)
        self._step_hz = axis[1] - axis[0]
        self._points = points

    def mean_and_jacobian(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """At controls u (n, 2): the mean (n, 2) and the Jacobian (n, 2, 2), [k, i, j] = d mean_i / d u_j."""
        values = self._interpolated(u)
        return values[:, :2], values[:, 2:].reshape(-1, 2, 2)

    def mean(self, u: np.ndarray) -> np.ndarray:
        """The interpolated mean (n, 2) at controls u (n, 2)."""
        return self._interpolated(u)[:, :2]

    def _interpolated(self, u: np.ndarray) -> np.ndarray:
        """Bilinear in the cell of each control (flat row indices: a step asks about a few dozen controls,
        so numpy's per-call overhead, not arithmetic, is the cost)."""
        scaled = (np.asarray(u, dtype=float) + self.f_max_hz) / self._step_hz
        cell = np.minimum(np.maximum(np.floor(scaled), 0.0), self._points - 2)
        t = np.minimum(np.maximum(scaled - cell, 0.0), 1.0)
        corner = (cell[:, 0] * self._points + cell[:, 1]).astype(np.intp)
        v = self._values
        low, high = v.take(corner, axis=0), v.take(corner + self._points, axis=0)
        ty = t[:, 1:]
        low += ty * (v.take(corner + 1, axis=0) - low)
        high += ty * (v.take(corner + self._points + 1, axis=0) - high)
        low += t[:, :1] * (high - low)
        return low
