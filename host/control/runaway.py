"""The runaway guard: a tracking run whose cellbot leaves its reference is stopped, not finished.

A model learned on another rig, a wrong camera calibration or the other coil
handedness all make the MPC push the cellbot the wrong way with full confidence:
the run would end far away with exit code 0. The guard watches each period's
measured motion against the reference and against what the model predicted for
the command just applied, and says why the field must go off when the cellbot is
too far from the reference, or keeps moving away from it while the model
predicts it approaches.
"""

from __future__ import annotations

import numpy as np

from ..settings import ControlSettings, SafetySettings
from ..settings_file import check_as

CAUSE = (
    "the model does not match this rig: a model from another rig or scenario, a wrong camera "
    "calibration, or the other coil handedness; collect circular training on this rig and fit a new model"
)
AWAY_FROM_FRACTION = (
    0.2  # moving away counts only beyond this share of distance_um (noise dominates closer in)
)


class RunawayGuard:
    """Period by period: `check(...)` is '' while the run may go on, else the reason to stop it."""

    def __init__(self, distance_um: float, away_s: float, dt_s: float):
        check_as(
            SafetySettings, runaway_distance_um=distance_um, runaway_away_s=away_s
        )  # the rig file's rules
        check_as(ControlSettings, dt_s=dt_s)
        self.distance_um = distance_um
        self.away_s = away_s
        self.dt_s = dt_s
        self._previous: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._away_for_s = 0.0

    def check(
        self, position_um: np.ndarray | None, reference_um: np.ndarray, predicted_velocity_um_s: np.ndarray
    ) -> str:
        """The cellbot's measured position now (None when not seen), the reference now, and the
        model's velocity for the command applied from now on."""
        if position_um is None:
            self._previous, self._away_for_s = None, 0.0
            return ""
        position, reference = np.asarray(position_um, float), np.asarray(reference_um, float)
        distance = float(np.linalg.norm(reference - position))
        if distance > self.distance_um:
            return (
                f"runaway: the cellbot is {distance:.0f} um from the reference, more than "
                f"runaway_distance_um = {self.distance_um:g}; field off. Likely cause: {CAUSE}"
            )
        if self._previous is not None:
            self._away_for_s = (
                self._away_for_s + self.dt_s if self._moved_away(position, self._previous) else 0.0
            )
            if self._away_for_s >= self.away_s:
                return (
                    f"runaway: the cellbot moved away from the reference for {self._away_for_s:.1f} s "
                    f"(runaway_away_s = {self.away_s:g}) while the model predicted it would approach; "
                    f"field off. Likely cause: {CAUSE}"
                )
        self._previous = (position, reference, np.asarray(predicted_velocity_um_s, float))
        return ""

    def _moved_away(self, position: np.ndarray, previous: tuple[np.ndarray, np.ndarray, np.ndarray]) -> bool:
        before, reference, predicted = previous
        to_reference = reference - before
        distance = float(np.linalg.norm(to_reference))
        if distance < AWAY_FROM_FRACTION * self.distance_um:
            return False
        direction = to_reference / distance
        moved = float(np.dot(position - before, direction))
        return moved < 0 and float(np.dot(predicted, direction)) > 0
