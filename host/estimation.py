"""Stage position and filtered velocity of the cellbot from its detections.

Velocity as the paper gets it: numerical differentiation with low-pass
filtering. Here a causal Savitzky-Golay filter: a least-squares polynomial of
degree `polyorder` through the last `window` detections, differentiated at the
newest one. It is fitted on the frames' own timestamps, so dropped or late
frames (irregular spacing) do not bias it; on uniform spacing it equals
scipy.signal.savgol_coeffs(window, polyorder, deriv=1, pos=window - 1).
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .settings import EstimatorSettings
from .settings_file import default_of, validate


def endpoint_derivative(t_s: np.ndarray, values: np.ndarray, polyorder: int) -> np.ndarray:
    """d/dt at t_s[-1] of the least-squares polynomial through (t_s, values); values (n,) or (n, d)."""
    t_s = np.asarray(t_s, dtype=float)
    tau = t_s - t_s[-1]
    scale = -tau[0] if tau[0] < 0 else 1.0  # tau in -1..0 keeps the Vandermonde matrix well conditioned
    weights = _endpoint_slope_weights(tuple(np.round(tau / scale, 12).tolist()), polyorder)
    return weights @ np.asarray(values, dtype=float) / scale


@functools.lru_cache(maxsize=256)
def _endpoint_slope_weights(tau: tuple[float, ...], polyorder: int) -> np.ndarray:
    """The row of the least-squares (minimum-norm) solve that gives the slope at tau = 0: kept, since
    frames mostly come at the same spacing, so the same few windows recur."""
    vander = np.vander(np.array(tau), polyorder + 1, increasing=True)
    return np.linalg.pinv(vander)[1]


@dataclass(frozen=True)
class EstimatedState:
    x_um: float = math.nan
    y_um: float = math.nan
    vx_um_s: float = math.nan
    vy_um_s: float = math.nan
    valid: bool = False  # found in this frame and the velocity window is full


class StateEstimator:
    """Feed every detection in time order; `update` returns the state at that detection.

    Position is the newest detection itself (the controller wants the
    measurement, not a lagging average). A detection more than `max_gap_s`
    after the previous one starts a new window (the old samples describe
    another motion); a detection not newer than the previous is ignored and
    counted in `out_of_order`.
    """

    def __init__(
        self,
        *,
        window: int = default_of(EstimatorSettings, "window"),
        polyorder: int = default_of(EstimatorSettings, "polyorder"),
        max_gap_s: float = default_of(EstimatorSettings, "max_gap_s"),
    ):
        validate(EstimatorSettings(window, polyorder, max_gap_s))  # the rig file's rules
        self.window = window
        self.polyorder = polyorder
        self.max_gap_s = max_gap_s
        self._t: deque = deque(maxlen=window)
        self._p: deque = deque(maxlen=window)
        self.out_of_order = 0

    @classmethod
    def from_settings(cls, estimator) -> StateEstimator:
        """From the rig file's [estimator] section (cellbot.settings.EstimatorSettings)."""
        return cls(window=estimator.window, polyorder=estimator.polyorder, max_gap_s=estimator.max_gap_s)

    def reset(self) -> None:
        self._t.clear()
        self._p.clear()

    def update(self, t_s: float, position_um: tuple[float, float] | None) -> EstimatedState:
        """Add one frame's detection (None when the cellbot was not found in it)."""
        if position_um is None or not all(map(math.isfinite, position_um)):
            last = self._p[-1] if self._p else (math.nan, math.nan)
            return EstimatedState(last[0], last[1])
        if self._t and t_s <= self._t[-1]:
            self.out_of_order += 1
            return EstimatedState(*position_um)
        if self._t and t_s - self._t[-1] > self.max_gap_s:
            self.reset()
        self._t.append(t_s)
        self._p.append(tuple(position_um))
        if len(self._t) < self.window:
            return EstimatedState(*position_um)
        vx, vy = endpoint_derivative(np.array(self._t), np.array(self._p), self.polyorder)
        return EstimatedState(position_um[0], position_um[1], float(vx), float(vy), True)
