"""The workflow's steps, each usable alone: collect, fit, track, iterate.

Every step takes an executor (jobs.py: this process on a simulated rig, or
the live stack's controller node) and writes what it produced (run log,
dataset, model) as it goes, so nothing is lost when a later step fails.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..control.metrics import TrackingMetrics, tracking_metrics
from ..learning.dataset import Dataset
from ..learning.gaussian_process import BinnedGaussianProcess
from ..learning.iterative import refine
from ..learning.model import CellbotModel
from ..rig import RigConfig
from .jobs import Executor, JobSpec, PathSpec, Progress
from .recentring import RecentringSettings
from .runlog import RunLog

TOLERANCE_UM = 10.0
MIN_TRAINING_COVERAGE = 0.9  # below this share of periods with the cellbot seen, collect_circular warns
log_warning = logging.getLogger(__name__).warning

__all__ = [
    "collect_circular",
    "run_log_of",
    "fit_model",
    "track",
    "metrics_of",
    "goto_outcome",
    "iterate",
    "PathSpec",
    "TOLERANCE_UM",
]


def collect_circular(
    executor: Executor,
    out: Path,
    *,
    sweeps: int = 3,
    steps_per_sweep: int = 160,
    recentring: RecentringSettings | None = None,
    on_period: Progress | None = None,
) -> tuple[RunLog, Dataset]:
    """Circular training: the run log (checkpointed, `out` with .run.npz) and the dataset (`out`)."""
    spec = JobSpec(
        "circular",
        str(run_log_of(out)),
        sweeps=sweeps,
        steps_per_sweep=steps_per_sweep,
        name=out.stem,
        recentring=recentring or RecentringSettings(),
    )
    log = executor.run(spec, on_period)
    dataset = log.to_dataset()
    dataset.save(out)
    kept = len(dataset) / max(len(log), 1)
    if kept < MIN_TRAINING_COVERAGE:
        top = float(dataset.frequency_hz.max()) if len(dataset) else 0.0
        reach = (
            ""
            if top >= log.array("frequency_hz").max() - 1e-9
            else f"; the data covers up to {top:g} Hz and the model extrapolates above that: re-centre the "
            "cellbot or shorten the run"
        )
        log_warning(
            f"circular training kept only {100 * kept:.0f} % of its periods (the cellbot was not seen in "
            f"the others: frames dropped, or carried out of view){reach}"
        )
    return log, dataset


def run_log_of(out: Path) -> Path:
    """Where the run log of a command writing `out` goes: beside it, as <stem>.run.npz."""
    return out.with_name(out.stem + ".run.npz")


def fit_model(datasets: list[Dataset], rig: RigConfig, *, with_gp: bool = True) -> CellbotModel:
    """Calibration + GP on the datasets, for commands up to the rig's f_max. Where the data
    stops short of f_max (a training run that lost the cellbot early), the linear calibration
    extrapolates and the GP's uncertainty grows: `collect_circular` warns when that happens."""
    merged = datasets[0]
    for more in datasets[1:]:
        merged = merged.merge(more)
    return CellbotModel.fit(
        merged, with_gp=with_gp, f_max_hz=rig.control.f_max_hz, fallback_lag_s=rig.control.fallback_lag_s
    )


def oracle_model(model: CellbotModel, true_velocity, rings: int = 16, headings: int = 48) -> CellbotModel:
    """What a perfect learner would hand the controller: calibration and GP fitted to the noise-free
    `true_velocity(u)` of a simulated rig on a polar grid of commands over `model`'s range, with `model`'s
    lag (the oracle knows the velocity map, not the dead time)."""
    radii = model.f_max_hz * np.arange(1, rings + 1) / rings
    angles = 2 * np.pi * np.arange(headings) / headings
    u = np.vstack(
        [[0.0, 0.0], (radii[:, None, None] * np.stack([np.cos(angles), np.sin(angles)], -1)).reshape(-1, 2)]
    )
    return CellbotModel.from_samples(
        u,
        np.asarray(true_velocity(u), dtype=float),
        model.velocity_unit,
        model.f_max_hz,
        lag_s=model.lag_s,
        gaussian_process=BinnedGaussianProcess(),
        metadata={**model.metadata, "sources": ["the simulator's noise-free velocity"]},
    )


def track(
    executor: Executor,
    model_path: Path,
    mode: str,
    path: PathSpec,
    out: Path,
    *,
    online: bool = False,
    allow_infeasible: bool = False,
    on_period: Progress | None = None,
) -> tuple[RunLog, TrackingMetrics]:
    """Track `path` with the MPC in `mode` ("none": the naive MPC on the model's linear calibration);
    `online` learns the GP during the run and leaves the updated model beside the run log;
    `allow_infeasible` runs even at a speed the model says no direction reaches (JobSpec)."""
    log = executor.run(track_job(model_path, mode, path, out, online, allow_infeasible), on_period)
    return log, metrics_of(log)


def track_job(
    model_path: Path,
    mode: str,
    path: PathSpec,
    out: Path,
    online: bool = False,
    allow_infeasible: bool = False,
) -> JobSpec:
    """The job `track` runs (`cellbot track` checks it before anything moves)."""
    return JobSpec(
        "track",
        str(out),
        model_path=str(model_path),
        mode=mode,
        online=online,
        path=path,
        allow_infeasible=allow_infeasible,
        name=out.stem,
    )


def metrics_of(log: RunLog, *, truth: bool = False) -> TrackingMetrics:
    """Tracking metrics of a run (measured positions; `truth` uses the simulator's ground truth)."""
    positions = log.array("true_position_um" if truth else "position_um")
    return tracking_metrics(
        positions,
        log.array("reference_um"),
        log.control_u,
        log.metadata["dt_s"],
        TOLERANCE_UM,
        log.metadata.get("speed_um_s"),
    )


def goto_outcome(log: RunLog, workspace, goal_um, tolerance_um: float = 5.0) -> dict:
    """Whether and when a goto run reached its goal, and how close the cellbot's outline came to an obstacle
    edge (measured positions; the simulator's true ones when the log has them)."""
    seen = log.array("found") > 0
    positions, times = log.array("position_um")[seen], log.array("time_s")[seen]
    distance = np.hypot(*(positions - np.asarray(goal_um, dtype=float)).T)
    reached = np.flatnonzero(distance <= tolerance_um)
    outcome = {
        "reached_goal": bool(len(reached)),
        "time_to_goal_s": float(times[reached[0]] - log.array("time_s")[0]) if len(reached) else None,
        "final_distance_um": float(distance[-1]) if len(distance) else None,
        "min_clearance_um": _min_clearance(workspace, positions),
    }
    truth = log.array("true_position_um")
    if np.isfinite(truth).all():
        outcome["min_true_clearance_um"] = _min_clearance(workspace, truth)
    return outcome


def _min_clearance(workspace, positions) -> float | None:
    if not len(positions) or not (workspace.circles or workspace.polygons or workspace.bounds_um):
        return None
    return float(workspace.clearance_um(positions).min())


def iterate(model: CellbotModel, logs: list[RunLog]) -> tuple[CellbotModel, int]:
    """Iterative training: add the tracking runs' samples the model has not seen, refit."""
    added = 0
    for log in logs:
        model, n = refine(model, log.to_dataset())
        added += n
    return model, added
