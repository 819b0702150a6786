"""Re-centring: bring a drifting cellbot back to where training started, between sweeps.

Circular training is open loop: a flow in the dish carries the cellbot away
sweep after sweep until it leaves the camera's view. At each break of the
script (circular training: between two sweeps) the linear actuation
calibration, fitted on the training samples so far, predicts the coming sweep's
path; if the cellbot is, or would get, farther than `radius_um` from the start,
a closed-loop phase first drives it back: proportional control on position
through the calibration inverted,

    u = G^-1 (gain_per_s (start - p) - drift),  |u| clipped to f_max,

until it is within `tolerance_um` (or `max_s` has passed). The script then
resumes where it paused, so the sweeps keep their design. The prediction can
miss (the calibration is linear: it knows no step-out, where a flow then wins);
a cellbot that gets farther than `interrupt_radius_um` in a sweep, about to
leave the view, is brought back at once and the sweep resumes after it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DataError
from ..learning.calibration import ActuationCalibration
from ..settings_file import check_bounds, setting


@dataclass(frozen=True)
class RecentringSettings:
    """When and how circular training brings the cellbot back (travels in a JobSpec as JSON)."""

    enabled: bool = setting(True, "re-centre between sweeps when needed")
    radius_um: float = setting(
        250.0,
        "re-centre when the cellbot is, or by the calibration's prediction of the coming sweep would get, "
        "farther than this from the start; the default keeps a 10x view (845 x 707 um) around a centred start and "
        "leaves a run without much drift untouched (the default scenario's sweeps reach ~220 um)",
        minimum=0.0,
    )
    interrupt_radius_um: float = setting(
        300.0,
        "in a sweep, re-centre at once when the cellbot gets this far from the start (the view of a 10x "
        "objective is 353 um from its centre to the top and bottom edges): the break's prediction missed, and "
        "the sweep resumes where it paused; inf: never",
        minimum=0.0,
    )
    tolerance_um: float = setting(5.0, "a re-centring phase ends this close to the start", above=0.0)
    gain_per_s: float = setting(1.0, "wanted speed towards the start per um of distance (1/s)", above=0.0)
    max_s: float = setting(
        60.0, "a phase that has not arrived by then gives up; the sweeps go on from there", above=0.0
    )

    def __post_init__(self) -> None:
        check_bounds(self)


class RecentringController:
    """Proportional control towards `target_um` through the linear actuation v = G u + drift.

    `fit(u, velocity)` takes training samples: the learning package's ActuationCalibration once they
    span two frequencies. Before that (the first frequency's sweeps, when a flow has already carried
    the cellbot far) the same least squares is solved here: a full heading turn at one frequency
    fixes G and the drift; only the frequency-dependent disturbance, which re-centring does not
    need, is left unknown, and that is what the calibration refuses to guess.
    """

    def __init__(self, target_um: np.ndarray, gain_per_s: float, f_max_hz: float):
        self.target_um = np.asarray(target_um, dtype=float)
        self.gain_per_s = gain_per_s
        self.f_max_hz = f_max_hz

    def fit(self, u: np.ndarray, velocity: np.ndarray) -> RecentringController:
        u, velocity = np.asarray(u, dtype=float), np.asarray(velocity, dtype=float)
        frequencies = np.unique(np.round(np.hypot(u[:, 0], u[:, 1]), 6))
        if len(frequencies[frequencies > 0]) >= 2:
            calibration = ActuationCalibration().fit(u, velocity)
            self.gain_matrix_, self.drift_ = calibration.gain_matrix_, calibration.drift_
            return self._checked()
        design = np.column_stack([u, np.ones(len(u))])
        if len(u) < 3 or np.linalg.matrix_rank(design) < 3:
            raise DataError("no full heading sweep recorded yet: the actuation cannot be calibrated")
        coefficients, *_ = np.linalg.lstsq(design, velocity, rcond=None)
        self.gain_matrix_, self.drift_ = coefficients[:2].T, coefficients[2]
        return self._checked()

    def _checked(self) -> RecentringController:
        if not np.isfinite(self.gain_matrix_).all() or np.linalg.cond(self.gain_matrix_) > 1e6:
            raise DataError(
                f"the fitted actuation gain {self.gain_matrix_.tolist()} cannot be inverted "
                "(did the cellbot move with the field?)"
            )
        return self

    def control(self, position_um: np.ndarray) -> np.ndarray:
        """The command vector u for a cellbot at `position_um`."""
        wanted = self.gain_per_s * (self.target_um - np.asarray(position_um, dtype=float))
        u = np.linalg.solve(self.gain_matrix_, wanted - self.drift_)
        norm = float(np.hypot(*u))
        return u * (self.f_max_hz / norm) if norm > self.f_max_hz else u

    def predict_path(self, position_um: np.ndarray, u: np.ndarray, dt_s: float) -> np.ndarray:
        """Positions after each of the commands `u` (n, 2), each held dt_s, open loop."""
        velocity = np.asarray(u, dtype=float) @ self.gain_matrix_.T + self.drift_
        return np.asarray(position_um, dtype=float) + np.cumsum(velocity * dt_s, axis=0)

    def distance_um(self, position_um: np.ndarray) -> float:
        return float(np.hypot(*(np.asarray(position_um, dtype=float) - self.target_um)))
