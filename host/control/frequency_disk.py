"""The frequency limit 0 <= |u| <= f_max as linear constraints.

|u| = f is the rotating-field frequency, so the true feasible set is a disk. A box
|u_x|, |u_y| <= f_max would allow sqrt(2) f_max along the diagonals. A regular
polygon inscribed in the disk keeps the problem a QP and never exceeds f_max: with
M sides the face normals point at angles 2 pi k / M and the faces lie at distance
f_max cos(pi / M) (M = 16 keeps 98.1 % of f_max in the worst direction). M is a
multiple of 4 so the faces normal to x and y are variable bounds (cheap in PIQP);
each remaining pair of opposite faces is one two-sided row.
"""

from __future__ import annotations

import math

import numpy as np


class FrequencyDisk:
    """Inscribed polygon of the disk |u| <= f_max_hz with `sides` sides."""

    def __init__(self, f_max_hz: float, sides: int = 16):
        if not np.isfinite(f_max_hz) or f_max_hz <= 0:
            raise ValueError(f"f_max_hz = {f_max_hz!r}; it must be a positive frequency in Hz")
        if sides < 4 or sides % 4:
            raise ValueError(f"sides = {sides!r}; it must be a multiple of 4")
        self.f_max_hz = float(f_max_hz)
        self.sides = int(sides)
        self.face_distance_hz = self.f_max_hz * np.cos(np.pi / sides)
        # One normal per pair of opposite faces, leaving out 0 and pi/2 (the bounds).
        angles = np.pi * np.arange(sides // 2) / (sides // 2)
        angles = angles[(angles != 0) & (np.arange(sides // 2) != sides // 4)]
        self.face_normals = np.column_stack([np.cos(angles), np.sin(angles)])

    @property
    def rows_per_step(self) -> int:
        return len(self.face_normals)

    def contains(self, u: np.ndarray, slack_hz: float = 0.0) -> np.ndarray:
        """Whether each control (..., 2) lies in the polygon (within slack_hz)."""
        u = np.asarray(u, dtype=float)
        limit = self.face_distance_hz + slack_hz
        inside = np.all(np.abs(u) <= limit, axis=-1)
        if self.rows_per_step:
            inside &= np.all(np.abs(u @ self.face_normals.T) <= limit, axis=-1)
        return inside

    def clip(self, u: np.ndarray) -> np.ndarray:
        """Scale a control (2,) onto the disk if it lies outside (guards solver tolerance).

        The scaled vector's norm can round to a hair above f_max; scaling by the
        float just below the ratio keeps |u| <= f_max exactly as computed.
        """
        norm = math.hypot(u[0], u[1])
        if norm <= self.f_max_hz:
            return u
        scale = self.f_max_hz / norm
        while math.hypot(u[0] * scale, u[1] * scale) > self.f_max_hz:
            scale = math.nextafter(scale, 0.0)
        return u * scale
