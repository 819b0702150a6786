"""The workflow's steps, each usable alone: collect, fit, track, iterate.

Every step takes a RigSession and the rig file's settings and writes what it
produced (run log, dataset, model) as it goes, so nothing is lost when a later
step fails.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ..control.config import MpcConfig
from ..control.controller import MpcController
from ..control.metrics import TrackingMetrics, tracking_metrics
from ..control.references import ArcLengthPath, circle, lemniscate, waypoints_from_csv
from ..control.script import CommandScript
from ..learning.dataset import Dataset
from ..learning.iterative import refine
from ..learning.model import CellbotModel
from ..rig import RigConfig
from .experiment import ScriptPolicy, TrackingPolicy, run_experiment
from .runlog import RunLog
from .session import RigSession

TOLERANCE_UM = 10.0
PATH_NAMES = ("lemniscate", "circle")

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class PathSpec:
    """Which reference to track: a named shape (size in um) or a CSV of waypoints, at a speed."""

    name: str = "lemniscate"
    size_um: float = 120.0  # lemniscate half width, circle radius
    speed_um_s: float = 10.0

    def build(self, start_um: np.ndarray) -> ArcLengthPath:
        """The path placed so that it starts where the cellbot is."""
        start = np.asarray(start_um, dtype=float)
        if self.name == "lemniscate":
            return lemniscate(self.size_um, self.speed_um_s, center_um=start - (self.size_um, 0.0))
        if self.name == "circle":
            return circle(self.size_um, self.speed_um_s, center_um=start - (self.size_um, 0.0))
        path = waypoints_from_csv(self.name, self.speed_um_s)
        return ArcLengthPath(path.points_um - path.points_um[0] + start, self.speed_um_s)


def collect_circular(session: RigSession, rig: RigConfig, out: Path, *, sweeps: int = 3,
                     steps_per_sweep: int = 160, on_period: Progress | None = None) -> tuple[RunLog, Dataset]:  # fmt: skip
    """Circular training: the run log (`out`.run.npz, checkpointed) and the dataset (`out`)."""
    script = CommandScript.circular(rig.control.f_max_hz, rig.control.amplitude, rig.control.dt_s,
                                    steps_per_sweep=steps_per_sweep, sweeps=sweeps)  # fmt: skip
    log = RunLog(metadata={"kind": "circular", "rig": rig.name, "name": out.stem, "dt_s": rig.control.dt_s},
                 path=_run_path(out))
    run_experiment(session, ScriptPolicy(script, rig.control.dt_s), log,
                   vision_lost_frames=rig.safety.vision_lost_frames, on_period=on_period)  # fmt: skip
    dataset = log.to_dataset()
    dataset.save(out)
    return log, dataset


def fit_model(datasets: list[Dataset], rig: RigConfig, *, with_gp: bool = True) -> CellbotModel:
    merged = datasets[0]
    for more in datasets[1:]:
        merged = merged.merge(more)
    return CellbotModel.fit(merged, with_gp=with_gp, f_max_hz=rig.control.f_max_hz)


def track(session: RigSession, rig: RigConfig, model: CellbotModel, mode: str, path: PathSpec, out: Path, *,
          on_period: Progress | None = None) -> tuple[RunLog, TrackingMetrics]:  # fmt: skip
    """Track `path` with the MPC in `mode` ("none" is the naive baseline); the run log goes to `out`."""
    config = replace(MpcConfig.from_settings(rig.control, rig=rig.name), mode=mode)
    controller = MpcController(config, model)
    reference = path.build(session.observe().position_um)
    log = RunLog(metadata={"kind": "track", "rig": rig.name, "name": out.stem, "mode": mode, "dt_s": config.dt_s,
                           "path": path.name, "speed_um_s": path.speed_um_s, "size_um": path.size_um,
                           "model_has_gp": model.has_gp}, path=out)  # fmt: skip
    run_experiment(session, TrackingPolicy(controller, reference), log,
                   vision_lost_frames=rig.safety.vision_lost_frames, on_period=on_period)  # fmt: skip
    return log, metrics_of(log, rig.control.dt_s)


def metrics_of(log: RunLog, dt_s: float, *, truth: bool = False) -> TrackingMetrics:
    """Tracking metrics of a run (measured positions; `truth` uses the simulator's ground truth)."""
    positions = log.array("true_position_um" if truth else "position_um")
    return tracking_metrics(positions, log.array("reference_um"), log.control_u, dt_s, TOLERANCE_UM)


def iterate(model: CellbotModel, logs: list[RunLog]) -> tuple[CellbotModel, int]:
    """Iterative training: add the tracking runs' samples the model has not seen, refit."""
    added = 0
    for log in logs:
        model, n = refine(model, log.to_dataset())
        added += n
    return model, added


def _run_path(out: Path) -> Path:
    return out.with_name(out.stem + ".run.npz")
