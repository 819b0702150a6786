"""Coil duties -> field vector per axis, through the rig's wiring and the coils' current lag.

The duties are what the firmware drives (signed, -1..1, coils +X -X +Y -Y +Z -Z),
each held until the next sample; the field is sampled on a uniform grid so the
rest of the physics is plain array arithmetic.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

COIL_COUNT = 6
COIL_AXIS = np.array([0, 0, 1, 1, 2, 2])  # coils +X -X +Y -Y +Z -Z drive axes x x y y z z


def settled_magnitude(frequency_hz, amplitude, time_constant_s: float):
    """|B| of a rolling field of `amplitude` at `frequency_hz` once the coils' first-order lag has settled:
    every axis is a sinusoid at that frequency, attenuated and delayed alike, so the field still rotates
    at it, only smaller (which takes the step-out down with it)."""
    omega_tau = 2.0 * np.pi * np.asarray(frequency_hz, dtype=float) * time_constant_s
    return np.asarray(amplitude, dtype=float) / np.sqrt(1.0 + omega_tau * omega_tau)


class CoilField:
    """Field B (normalised: duty 1 on both coils of an axis, default wiring, gives 1) from held duties.

    B_axis = 0.5 * (w_plus * duty_plus + w_minus * duty_minus), then a first-order
    lag with time constant `time_constant_s` (coil L/R; 0 for none).
    """

    def __init__(self, wiring, time_constant_s: float = 0.0):
        wiring = np.asarray(wiring, dtype=float)
        if wiring.shape != (COIL_COUNT,):
            raise ValueError(f"wiring has shape {wiring.shape}; give 6 values for coils +X -X +Y -Y +Z -Z")
        if time_constant_s < 0:
            raise ValueError(f"time_constant_s = {time_constant_s}; a coil time constant is >= 0")
        self._duty_to_field = np.zeros((COIL_COUNT, 3))
        self._duty_to_field[np.arange(COIL_COUNT), COIL_AXIS] = 0.5 * wiring
        self.time_constant_s = float(time_constant_s)
        self._held = np.zeros(COIL_COUNT)  # duty in force at the last sampled time
        self._pending_t = np.empty(0)
        self._pending_duty = np.empty((0, COIL_COUNT))
        self.field = np.zeros(3)  # B at the last sampled time

    def push(self, t_s, duties) -> None:
        """Queue duty samples (k,) times and (k, 6) duties; each holds until the next one."""
        t_s = np.asarray(t_s, dtype=float).reshape(-1)
        duties = np.asarray(duties, dtype=float)
        if duties.shape != (len(t_s), COIL_COUNT):
            raise ValueError(
                f"duties have shape {duties.shape}; give ({len(t_s)}, 6) for {len(t_s)} sample times "
                "(coils +X -X +Y -Y +Z -Z)"
            )
        if len(t_s) == 0:
            return
        peak = np.abs(duties).max()
        if not (peak <= 1.0 + 1e-9 and np.isfinite(t_s).all()):  # a NaN duty fails the comparison too
            if not (np.isfinite(t_s).all() and np.isfinite(duties).all()):
                raise ValueError("duty samples contain NaN or infinity; give finite times and duties")
            raise ValueError(f"a duty is {peak:.4g}; duties are signed fractions in -1..1")
        if (t_s[1:] < t_s[:-1]).any() or (len(self._pending_t) and t_s[0] < self._pending_t[-1]):
            raise ValueError("duty sample times go backwards; give them in non-decreasing order")
        self._pending_t = np.concatenate([self._pending_t, t_s])
        self._pending_duty = np.concatenate([self._pending_duty, duties])

    def sample(self, grid_t: np.ndarray, step_s: float) -> np.ndarray:
        """B (M, 3) at the uniform grid `grid_t` (spacing `step_s`), consuming the samples it passes."""
        duties = np.concatenate([self._held[None, :], self._pending_duty])
        held = np.searchsorted(self._pending_t, grid_t + 1e-6 * step_s, side="right")  # rounding-proof
        commanded = np.take(duties @ self._duty_to_field, held, axis=0)  # take: a third of indexing's cost
        if self.time_constant_s > 0:
            decay = np.exp(-step_s / self.time_constant_s)
            field, _ = lfilter(
                [1.0 - decay], [1.0, -decay], commanded, axis=0, zi=decay * self.field[None, :]
            )
        else:
            field = commanded
        used = held[-1]
        self._held = duties[used]
        self._pending_t, self._pending_duty = self._pending_t[used:], self._pending_duty[used:]
        self.field = field[-1].copy()
        return field
