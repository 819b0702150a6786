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
    mean/max_contour_error_um: distance to the path (the polyline of all the run's
    references), not to the time-indexed point: what a path follower is judged on.
    progress_rate: arc length of the path covered per second (each position projected onto
    the path near the previous projection) over the path speed; 1 keeps the schedule.
    """

    samples: int
    mean_error_um: float
    rms_error_um: float
    max_error_um: float
    tolerance_um: float
    fraction_within_tolerance: float
    time_within_tolerance_s: float
    control_effort_hz2_s: float
    mean_contour_error_um: float
    max_contour_error_um: float
    progress_rate: float

    def to_dict(self) -> dict:
        return asdict(self)


def tracking_metrics(
    positions_um: np.ndarray,
    references_um: np.ndarray,
    controls_hz: np.ndarray,
    dt_s: float,
    tolerance_um: float,
    path_speed_um_s: float | None = None,
) -> TrackingMetrics:
    """Metrics from positions p_k and references r_k (n, 2) sampled at dt_s, and the controls u_k (m, 2).

    path_speed_um_s: the reference's speed along the path (None: its arc length over the run's time)."""
    positions = np.asarray(positions_um, dtype=float)
    references = np.asarray(references_um, dtype=float)
    controls = np.asarray(controls_hz, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 2 or positions.shape != references.shape:
        raise ValueError(
            f"positions {positions.shape} and references {references.shape} must be equal (n, 2) arrays"
        )
    if len(positions) == 0:
        raise ValueError("no samples: a run needs at least one position")
    if controls.ndim != 2 or controls.shape[1] != 2:
        raise ValueError(f"controls have shape {controls.shape}; give an (m, 2) array of u in Hz")
    if not np.isfinite(dt_s) or dt_s <= 0:
        raise ValueError(f"dt_s = {dt_s!r}; it must be a positive period in s")
    if not np.isfinite(tolerance_um) or tolerance_um < 0:
        raise ValueError(f"tolerance_um = {tolerance_um!r}; it must be a non-negative distance in um")
    if not (
        np.all(np.isfinite(positions)) and np.all(np.isfinite(references)) and np.all(np.isfinite(controls))
    ):
        raise ValueError(
            "positions, references or controls contain a non-finite value (drop lost-track samples first)"
        )
    error = np.hypot(*(positions - references).T)
    contour = contour_errors(positions, references)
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
        mean_contour_error_um=float(contour.mean()),
        max_contour_error_um=float(contour.max()),
        progress_rate=progress_rate(positions, references, dt_s, path_speed_um_s),
    )


def _segments(path_um: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start points, vectors and start arc lengths of a polyline's segments of non-zero length."""
    steps = np.diff(path_um, axis=0)
    lengths = np.hypot(*steps.T)
    arc = np.concatenate([[0.0], np.cumsum(lengths)])[:-1]
    keep = lengths > 0
    return path_um[:-1][keep], steps[keep], arc[keep]


def _projections(points: np.ndarray, starts: np.ndarray, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance from each point (n, 2) to each segment (m), and the fraction along it of the nearest point."""
    offset = points[:, None, :] - starts[None]
    fraction = np.clip(np.einsum("nmi,mi->nm", offset, steps) / np.einsum("mi,mi->m", steps, steps), 0.0, 1.0)
    return np.hypot(*(offset - fraction[..., None] * steps[None]).transpose(2, 0, 1)), fraction


def contour_errors(positions_um: np.ndarray, path_um: np.ndarray) -> np.ndarray:
    """Distance (um) from each position to the polyline path_um (a point when it does not move)."""
    starts, steps, _ = _segments(np.asarray(path_um, dtype=float))
    if not len(steps):
        return np.hypot(*(positions_um - path_um[0]).T)
    return _projections(positions_um, starts, steps)[0].min(axis=1)


def progress_rate(
    positions_um: np.ndarray,
    path_um: np.ndarray,
    dt_s: float,
    path_speed_um_s: float | None = None,
    window_um: float = 30.0,
) -> float:
    """Path length covered per second over the path speed. Each position is projected onto the
    segments within window_um of arc of the previous projection, so a path that crosses itself
    (the lemniscate's centre) is not jumped across; NaN for a reference that does not move."""
    starts, steps, arc = _segments(np.asarray(path_um, dtype=float))
    duration = dt_s * (len(positions_um) - 1)
    speed = (
        (arc[-1] + np.hypot(*steps[-1])) / duration
        if path_speed_um_s is None and len(steps)
        else path_speed_um_s
    )
    if not len(steps) or duration <= 0 or not speed:
        return float("nan")
    distance, fraction = _projections(positions_um, starts, steps)
    along = arc[None] + fraction * np.hypot(*steps.T)[None]
    covered = [0.0]
    for k in range(len(positions_um)):
        near = np.abs(along[k] - covered[-1]) <= window_um
        best = np.argmin(np.where(near, distance[k], np.inf)) if near.any() else np.argmin(distance[k])
        covered.append(float(along[k, best]))
    return float((covered[-1] - covered[1]) / (duration * speed))
