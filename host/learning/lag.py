"""Command-to-motion lag: estimate it, and pair each velocity with its cause.

Motion answers a command late (camera exposure, tracking, the robot's own
response, and any lag in how the velocity was estimated). Paired naively, a
heading sweep then looks rotated. The lag is found as the dead time that best
explains the velocity with a smooth map of the command (the linear actuation map,
the drift and a heading bias: `heading_harmonics`); `align_commands` pairs each
velocity sample with the command that caused it, `lag_s` earlier. With the linear
map alone a heading bias the map cannot hold is partly absorbed by a wrong lag:
circular training's lag was then off by a quarter frame or more where the bias
was strong, up to 1.5 frames.

A sample's velocity is its displacement over one frame interval [t, t + dt], so it
is the motion of the commands in effect over [t - lag, t + dt - lag]. Commands are
held between frames, so for a lag that is not a whole number of frames that
window holds two commands, and the cause is their mean weighted by the time each
was in effect (exact for a map linear in its features: their mean so weighted).
A closed-loop run changes its command every frame; paired with one of the two commands instead, its held-out velocity
error was twice as large on a rig of 140 ms latency. The lag is therefore found to
a quarter of a frame, not to whole frames.
"""

from __future__ import annotations

import logging

import numpy as np

from ..errors import DataError
from .dataset import Dataset

log_warning = logging.getLogger(__name__).warning

# heading harmonics in the map the lag is scored with: the heading biases rigs show are smooth (the simulated
# distribution draws up to the third); scored with the linear map alone, circular training's lag was off by
# 0.019-0.028 s on average against the closed-loop run's (50 scenarios each of 4 seeds), with this map
# 0.010-0.013 s (the closed-loop run's own: 0.008-0.009 s off the simulated latency plus coil L/R)
HARMONICS = 4


def align_commands(dataset: Dataset, lag_s: float) -> Dataset:
    """Samples whose command is the one that caused their velocity, lag_s earlier (see the module
    docstring: a mean of two held commands for a lag between frames).

    Samples within lag_s of their segment's start have no known cause and are
    dropped.
    """
    if lag_s == 0:
        return dataset
    first, following, share = _causes(dataset, lag_s)
    keep = first >= 0
    first, following, share = first[keep], following[keep], share[keep]
    shifted = dataset.subset(keep)
    u = _blended(dataset.command, first, following, share)
    held = share == 0  # one command: kept as it was, not round-tripped through its vector
    return Dataset(
        shifted.time_s,
        shifted.position,
        np.where(held, dataset.frequency_hz[first], np.hypot(u[:, 0], u[:, 1])),
        np.where(held, dataset.heading_rad[first], np.arctan2(u[:, 1], u[:, 0]) % (2 * np.pi)),
        shifted.velocity,
        shifted.segment,
        dataset.position_unit,
        dataset.velocity_unit,
        dict(dataset.metadata),
    )


def estimate_lag(
    dataset: Dataset, max_lag_s: float = 2.0, step_s: float | None = None, harmonics: int = HARMONICS
) -> float:
    """The lag in 0..max_lag_s minimising the squared residual of a smooth map of the command (see
    `lag_costs`)."""
    lags, costs = lag_costs(dataset, max_lag_s, step_s, harmonics)
    return float(lags[int(np.argmin(costs))])


def lag_costs(
    dataset: Dataset, max_lag_s: float = 2.0, step_s: float | None = None, harmonics: int = HARMONICS
) -> tuple[np.ndarray, np.ndarray]:
    """(candidate lags, the mean squared residual at each of the least-squares map of the command's
    `heading_harmonics`: the linear actuation map, the drift and a heading bias up to that harmonic).

    All candidate lags are scored on the same samples (those at least the largest
    candidate into their segment), which must be at least half the samples. When
    the segments are too short for that (a camera that drops frames splits the
    recording), the search stops at the longest lag they allow, with a warning;
    a dataset too fragmented for any lag raises DataError. step_s defaults to a
    quarter of the median frame interval. In heading sweeps of one direction at one
    rate a lag is equivalent to a rotation and the minimum is shallow (only the
    frequency steps pin it down); circular training alternates the direction, and a
    closed-loop run, whose command changes every period, pins it down best.
    """
    intervals = np.diff(dataset.time_s)[np.diff(dataset.segment) == 0]
    if len(intervals) == 0:
        raise DataError("the dataset has no two consecutive samples; cannot estimate a lag")
    step_s = step_s or float(np.median(intervals)) / 4
    lags = np.arange(0.0, max_lag_s + step_s / 2, step_s)
    causes = [_causes(dataset, float(lag)) for lag in lags]
    keep = np.array([(first >= 0).sum() for first, _, _ in causes]) >= max(len(dataset) // 2, 2)
    usable = lags[keep]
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
    lags, causes = usable, [c for c, kept in zip(causes, keep) if kept]
    scored = causes[-1][0] >= 0
    velocity = dataset.velocity[scored]
    features = heading_harmonics(dataset.command, harmonics)
    costs = []
    for cause in causes:
        x = _blended(features, *(part[scored] for part in cause))
        weights, *_ = np.linalg.lstsq(x, velocity, rcond=None)
        costs.append(np.mean((velocity - x @ weights) ** 2))
    return lags, np.asarray(costs)


def heading_harmonics(command: np.ndarray, harmonics: int = HARMONICS) -> np.ndarray:
    """Features (N, 2 + 2 harmonics) of commands u (N, 2) whose linear span holds the drift, the linear
    actuation map and a heading bias up to the given harmonic proportional to the frequency:
    1, f, f cos(n h), f sin(n h) for n = 1..harmonics (f = |u|, h its heading)."""
    f = np.hypot(command[:, 0], command[:, 1])
    h = np.arctan2(command[:, 1], command[:, 0])
    n = np.arange(1, harmonics + 1)
    return np.column_stack(
        [np.ones(len(command)), f, f[:, None] * np.cos(n * h[:, None]), f[:, None] * np.sin(n * h[:, None])]
    )


def _median_segment_s(dataset: Dataset) -> float:
    spans = [np.ptp(dataset.time_s[dataset.segment == seg]) for seg in np.unique(dataset.segment)]
    return float(np.median(spans)) if spans else 0.0


def _causes(dataset: Dataset, lag_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per sample, the commands in effect over its frame interval moved lag_s back: (index of the first,
    -1 where it precedes the sample's segment; index of the next; the next one's share of the interval)."""
    if lag_s < 0:
        raise DataError(f"lag_s must be >= 0 (got {lag_s})")
    first = np.empty(len(dataset), dtype=np.int64)
    share = np.zeros(len(dataset))
    tolerance_s = 1e-9  # a lag of exactly k frame intervals must find frame k back despite rounding
    intervals = np.diff(dataset.time_s)[np.diff(dataset.segment) == 0]
    typical_s = float(np.median(intervals)) if len(intervals) else 0.0
    for seg in np.unique(dataset.segment):
        rows = np.flatnonzero(dataset.segment == seg)
        times = dataset.time_s[rows]
        local = np.searchsorted(times, times - lag_s + tolerance_s, side="right") - 1
        first[rows] = rows[0] + local
        first[rows[times - lag_s < times[0] - tolerance_s]] = -1
        duration = np.append(np.diff(times), typical_s)  # the segment's last sample: a typical frame
        following = np.minimum(local + 1, len(rows) - 1)
        overlap = times - lag_s + duration - times[following] - tolerance_s
        earlier = local < np.arange(
            len(rows)
        )  # else the window starts in the sample's own period: one command
        share[rows] = np.where(earlier, np.clip(overlap / np.maximum(duration, 1e-12), 0, 1), 0.0)
    return first, np.minimum(first + 1, len(dataset) - 1), share


def _blended(rows: np.ndarray, first: np.ndarray, following: np.ndarray, share: np.ndarray) -> np.ndarray:
    """The time-weighted mean of each sample's two causes' rows (commands, or their features)."""
    return (1 - share)[:, None] * rows[first] + share[:, None] * rows[following]
