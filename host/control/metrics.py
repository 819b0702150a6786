"""Tracking metrics of one run: how far from the reference, how long within tolerance, at what effort."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class TrackingMetrics:
    """Errors are 2-norms |p_k - r_k| in um over the run's samples.

    fraction_within_tolerance: share of samples with error <= tolerance_um (each
    sample stands for one control period, so it is also the share of time).
    control_effort_hz2_s: sum_k |u_k|^2 dt_s, the energy-like integral of the squared
    command frequency (what the MPC's R term penalises).
    """

    samples: int
    mean_error_um: float
    rms_error_um: float
    max_error_um: float
    tolerance_um: float
    fraction_within_tolerance: float
    time_within_tolerance_s: float
    control_effort_hz2_s: float

    def to_dict(self) -> dict:
        return asdict(self)


def tracking_metrics(positions_um: np.ndarray, references_um: np.ndarray, controls_hz: np.ndarray,
                     dt_s: float, tolerance_um: float) -> TrackingMetrics:
    """Metrics from positions p_k and references r_k (n, 2) sampled at dt_s, and the controls u_k (m, 2)."""
    positions = np.asarray(positions_um, dtype=float)
    references = np.asarray(references_um, dtype=float)
    controls = np.asarray(controls_hz, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 2 or positions.shape != references.shape:
        raise ValueError(f"positions {positions.shape} and references {references.shape} must be equal (n, 2) arrays")
    if len(positions) == 0:
        raise ValueError("no samples: a run needs at least one position")
    if controls.ndim != 2 or controls.shape[1] != 2:
        raise ValueError(f"controls have shape {controls.shape}; give an (m, 2) array of u in Hz")
    if not np.isfinite(dt_s) or dt_s <= 0:
        raise ValueError(f"dt_s = {dt_s!r}; it must be a positive period in s")
    if not np.isfinite(tolerance_um) or tolerance_um < 0:
        raise ValueError(f"tolerance_um = {tolerance_um!r}; it must be a non-negative distance in um")
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(references)) and np.all(np.isfinite(controls))):
        raise ValueError("positions, references or controls contain a non-finite value (drop lost-track samples first)")
    error = np.hypot(*(positions - references).T)
    within = float(np.mean(error <= tolerance_um))
    return TrackingMetrics(
        samples=len(error),
        mean_error_um=float(error.mean()),
        rms_error_um=float(np.sqrt(np.mean(error**2))),
        max_error_um=float(error.max()),
        tolerance_um=float(tolerance_um),
        fraction_within_tolerance=within,
        time_within_tolerance_s=within * len(error) * dt_s,
        control_effort_hz2_s=float(np.sum(controls**2) * dt_s),
    )
