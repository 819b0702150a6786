"""The model's persistent miss, measured during the run: a disturbance observer on the velocity residual.

A learned model can be wrong where its training never went the way a controller drives: a
cellbot that slips when its heading jumps near step-out stalls against a flow that the model
says it beats, and the MPC, trusting the model, keeps commanding the same stall. Each period
the observer compares the motion measured over the last period with the model's prediction
for the command that caused it; an exponential mean of that residual (time constant
`time_constant_s`) estimates the miss, and only its part beyond `significance` standard errors
of the mean is handed to the prediction, so that a run where the model is right (a residual of
pure Brownian motion and tracking noise) gets no correction at all.
"""

from __future__ import annotations

import numpy as np

MIN_SAMPLES = 10  # periods before a correction: a spread from fewer is no measure of significance


class ResidualObserver:
    """correction (2,): what to add to the model's predicted velocity over the horizon (velocity units)."""

    def __init__(self, time_constant_s: float, dt_s: float, significance: float = 3.0):
        self.rate = min(1.0, dt_s / time_constant_s) if time_constant_s > 0 else 0.0
        self.dt_s = dt_s
        self.significance = significance
        self.reset()

    def reset(self) -> None:
        """Forget the miss (a new run, a new model, or the field was off)."""
        self._mean = np.zeros(2)
        self._square = np.zeros(2)
        self._samples = 0
        self._expected: tuple[np.ndarray, np.ndarray] | None = None
        self.correction = np.zeros(2)

    def expect(self, position: np.ndarray, velocity: np.ndarray) -> None:
        """The period that starts now at `position`, over which the model predicts `velocity`."""
        if self.rate:
            self._expected = (np.array(position, dtype=float), np.array(velocity, dtype=float))

    def measure(self, position: np.ndarray) -> None:
        """The position at the end of the expected period: learn the residual, update the correction."""
        if self._expected is None:
            return
        start, predicted = self._expected
        self._expected = None
        residual = (np.asarray(position, dtype=float) - start) / self.dt_s - predicted
        if not np.isfinite(residual).all():
            return
        self._samples += 1
        rate = max(self.rate, 1.0 / self._samples)  # the plain mean until the window is full
        self._mean += rate * (residual - self._mean)
        self._square += rate * (residual * residual - self._square)
        spread = np.sqrt(np.maximum(self._square - self._mean**2, 0.0))
        window = min(self._samples, 2.0 / self.rate - 1.0)  # samples an exponential mean averages
        margin = self.significance * spread / np.sqrt(window)
        if self._samples >= MIN_SAMPLES:
            self.correction = np.sign(self._mean) * np.maximum(np.abs(self._mean) - margin, 0.0)
