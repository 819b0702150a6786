"""Experiment jobs: what to run, as data, so the same job runs here or in the controller node.

A `JobSpec` names the experiment (circular training or tracking, with or without
online learning) and where its run log goes (circular training re-centres a drifting cellbot between sweeps
as its `recentring` settings say). `build_experiment` turns it into an
Experiment for a rig. An executor runs it: `LocalExecutor` on a RigSession in
this process (the simulated rig in lockstep);
`cellbot.workflow.bus_session.BusExecutor` asks the controller node of a live
stack to run it.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Literal, Protocol

import numpy as np

from ..control.config import MpcConfig
from ..control.controller import MpcController
from ..control.references import ArcLengthPath, circle, lemniscate, waypoints_from_csv
from ..control.script import CommandScript
from ..learning.model import CellbotModel
from ..learning.online import OnlineLearner
from ..rig import RigConfig
from .experiment import Experiment, RecentringScriptPolicy, ScriptPolicy, TrackingPolicy, run_experiment
from .recentring import RecentringSettings
from .runlog import RunLog
from .session import RigSession

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class PathSpec:
    """Which reference to track: a named shape (size in um) or a CSV of waypoints, at a speed."""

    name: str = "lemniscate"
    size_um: float = 120.0  # lemniscate half width, circle radius
    speed_um_s: float = 15.0
    laps: int = 1  # times round a closed path (lemniscate, circle); an open one is held at its end

    def build(self, start_um: np.ndarray) -> ArcLengthPath:
        """The path placed so that it starts where the cellbot is."""
        start = np.asarray(start_um, dtype=float)
        if self.name == "lemniscate":
            return lemniscate(self.size_um, self.speed_um_s, center_um=start - (self.size_um, 0.0))
        if self.name == "circle":
            return circle(self.size_um, self.speed_um_s, center_um=start - (self.size_um, 0.0))
        path = waypoints_from_csv(self.name, self.speed_um_s)
        return ArcLengthPath(path.points_um - path.points_um[0] + start, self.speed_um_s)


@dataclass(frozen=True)
class JobSpec:
    kind: Literal["circular", "track"]
    log_path: str
    sweeps: int = 3  # circular: heading sweeps per frequency
    steps_per_sweep: int = 160
    recentring: RecentringSettings = field(default_factory=RecentringSettings)  # circular: between sweeps
    model_path: str = ""  # track: model file
    mode: str = "gp_constant"  # track: MPC mode; "none" is the naive MPC on the linear calibration
    online: bool = False  # track: learn the GP during the run (cellbot.learning.online), model saved beside the log
    path: PathSpec = field(default_factory=PathSpec)
    name: str = ""
    owner: str = ""  # the client's token (bus_session.CLIENT_TOKENS): the job aborts when it vanishes

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> JobSpec:
        data = json.loads(text)
        return cls(**{**data, "path": PathSpec(**data.get("path", {})),
                      "recentring": RecentringSettings(**data.get("recentring", {}))})  # fmt: skip


def build_experiment(spec: JobSpec, rig: RigConfig, start_um: np.ndarray) -> Experiment:
    """The experiment a job describes, on this rig, starting where the cellbot is."""
    cfg = rig.control
    metadata = {"kind": spec.kind, "rig": rig.name, "name": spec.name or Path(spec.log_path).stem, "dt_s": cfg.dt_s}
    log = RunLog(metadata=metadata, path=Path(spec.log_path))
    if spec.kind == "circular":
        script = CommandScript.circular(cfg.f_max_hz, cfg.amplitude, cfg.dt_s, steps_per_sweep=spec.steps_per_sweep,
                                        sweeps=spec.sweeps)  # fmt: skip
        policy = ScriptPolicy(script, cfg.dt_s)
        if spec.recentring.enabled:
            policy = RecentringScriptPolicy(policy, log, spec.recentring, cfg.f_max_hz, cfg.amplitude)
        metadata.update(recentring=asdict(spec.recentring))
    elif spec.kind == "track":
        model = CellbotModel.load(spec.model_path)
        if spec.mode == "none":
            model = model.linear_only()
        if spec.online and not model.has_gp:
            raise ValueError("online learning needs a model with a GP; the naive MPC (--no-gp) has none: "
                             "track with --no-online")
        learner = OnlineLearner(model) if spec.online else None
        config = replace(MpcConfig.from_settings(cfg, rig=rig.name), mode=spec.mode)
        policy = TrackingPolicy(MpcController(config, learner.model if learner else model), spec.path.build(start_um),
                                laps=spec.path.laps)
        metadata.update(mode=spec.mode, path=spec.path.name, speed_um_s=spec.path.speed_um_s,
                        size_um=spec.path.size_um, laps=spec.path.laps, model=spec.model_path,
                        model_has_gp=model.has_gp, online=spec.online)  # fmt: skip
        return Experiment(policy, log, vision_lost_frames=rig.safety.vision_lost_frames, learner=learner)
    else:
        raise ValueError(f"unknown job kind {spec.kind!r}; use circular or track")
    return Experiment(policy, log, vision_lost_frames=rig.safety.vision_lost_frames)


class Executor(Protocol):
    def run(self, spec: JobSpec, on_period: Progress | None = None) -> RunLog:
        """Run the job to its end; its run log (also saved at spec.log_path)."""


@dataclass
class LocalExecutor:
    """Runs jobs on a RigSession in this process."""

    session: RigSession
    rig: RigConfig

    def run(self, spec: JobSpec, on_period: Progress | None = None) -> RunLog:
        experiment = build_experiment(spec, self.rig, self.session.observe().position_um)
        return run_experiment(self.session, experiment, on_period)
