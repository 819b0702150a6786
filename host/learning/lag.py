"""Command-to-motion lag: estimate it, and pair each velocity with its cause.

Motion answers a command late (camera exposure, tracking, the robot's own
response, and any lag in how the velocity was estimated). Paired naively, a
heading sweep then looks rotated. The lag is found as the dead time that best
explains the velocity with the linear actuation map; `align_commands` pairs each
velocity sample with the command that was in effect `lag_s` earlier (commands
are held between frames, so it looks the command up, never interpolates it).
"""

from __future__ import annotations

import logging

import numpy as np

from ..errors import DataError
from .calibration import ActuationCalibration
from .dataset import Dataset

log_warning = logging.getLogger(__name__).warning


def align_commands(dataset: Dataset, lag_s: float) -> Dataset:
    """Samples whose command is the one in effect lag_s before their velocity.

    Samples within lag_s of their segment's start have no known cause and are
    dropped.
    """
    if lag_s == 0:
        return dataset
    source = _command_source(dataset, lag_s)
    keep = source >= 0
    shifted = dataset.subset(keep)
    return Dataset(
        shifted.time_s,
        shifted.position,
        dataset.frequency_hz[source[keep]],
        dataset.heading_rad[source[keep]],
        shifted.velocity,
        shifted.segment,
        dataset.position_unit,
        dataset.velocity_unit,
        dict(dataset.metadata),
    )


def estimate_lag(dataset: Dataset, max_lag_s: float = 2.0, step_s: float | None = None) -> float:
    """The lag in 0..max_lag_s minimising the linear calibration's squared residual.

    All candidate lags are scored on the same samples (those at least the largest
    candidate into their segment), which must be at least half the samples. When
    the segments are too short for that (a camera that drops frames splits the
    recording), the search stops at the longest lag they allow, with a warning;
    a dataset too fragmented for any lag raises DataError. step_s defaults to half
    the median frame interval. On a pure constant-rate heading sweep a lag is nearly
    equivalent to a rotation; the frequency steps and speed changes are what pin it
    down, so the minimum is shallow there.
    """
    intervals = np.diff(dataset.time_s)[np.diff(dataset.segment) == 0]
    if len(intervals) == 0:
        raise DataError("the dataset has no two consecutive samples; cannot estimate a lag")
    step_s = step_s or float(np.median(intervals)) / 2
    lags = np.arange(0.0, max_lag_s + step_s / 2, step_s)
    scored_counts = np.array([(_command_source(dataset, float(lag)) >= 0).sum() for lag in lags])
    usable = lags[scored_counts >= max(len(dataset) // 2, 2)]
    if len(usable) < 2:
        raise DataError(
            f"the recording is split into pieces too short to estimate a lag (median "
            f"{_median_segment_s(dataset):.2f} s); give the lag (--lag-s) or record with fewer lost frames"
        )
    if usable[-1] < lags[-1]:
        log_warning(
            f"lag searched only up to {usable[-1]:.2f} s, not {max_lag_s:g} s: the recording's pieces are "
            f"short (median {_median_segment_s(dataset):.2f} s, frames lost)"
        )
    lags = usable
    scored = _command_source(dataset, float(lags[-1])) >= 0
    velocity = dataset.velocity[scored]
    costs = []
    for lag in lags:
        source = _command_source(dataset, float(lag))[scored]
        u = dataset.command[source]
        fit = ActuationCalibration().fit(u, velocity)
        costs.append(np.mean((velocity - fit.predict(u)) ** 2))
    return float(lags[int(np.argmin(costs))])


def _median_segment_s(dataset: Dataset) -> float:
    spans = [np.ptp(dataset.time_s[dataset.segment == seg]) for seg in np.unique(dataset.segment)]
    return float(np.median(spans)) if spans else 0.0


def _command_source(dataset: Dataset, lag_s: float) -> np.ndarray:
    """Index of the sample whose command was in effect lag_s before each sample (-1: none)."""
    if lag_s < 0:
        raise DataError(f"lag_s must be >= 0 (got {lag_s})")
    source = np.empty(len(dataset), dtype=np.int64)
    tolerance_s = 1e-9  # a lag of exactly k frame intervals must find frame k back despite rounding
    for seg in np.unique(dataset.segment):
        rows = np.flatnonzero(dataset.segment == seg)
        times = dataset.time_s[rows]
        source[rows] = rows[0] + np.searchsorted(times, times - lag_s + tolerance_s, side="right") - 1
        source[rows[times - lag_s < times[0] - tolerance_s]] = -1
    return source
