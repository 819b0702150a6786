"""Experiment jobs: what to run, as data, so the same job runs here or in the controller node.

A `JobSpec` names the experiment (circular training or tracking, with or without
online learning) and where its run log goes (circular training re-centres a
drifting cellbot between sweeps as its `recentring` settings say). `check_job`
refuses, before anything moves, a job that cannot run to its end: a log path
that cannot be written, a CSV or model that does not load, a path larger than
the rig's workspace or a speed no direction of the model reaches; `path_schedule`
is the feasibility check of a path at a speed (cellbot.control.feasibility on the
rig's frequency disk) that `check_job`, `cellbot track` and the dashboard share.
`build_experiment` turns it into an Experiment for a rig, refusing a path that
would leave the workspace from where the cellbot is. An executor runs it:
`LocalExecutor` on a RigSession in
this process (the simulated rig in lockstep);
`cellbot.workflow.bus_session.BusExecutor` asks the controller node of a live
stack to run it.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Literal, Protocol

import numpy as np

from ..control.config import MpcConfig
from ..control.constrained import ConstrainedController
from ..control.constraints import Workspace
from ..control.contouring import ContouringController
from ..control.controller import MpcController
from ..control.feasibility import MARGIN, Schedule, check_schedule, top_speeds
from ..control.frequency_limit import frequency_limit
from ..control.obstacle_files import keep_out_circles, load_obstacles
from ..control.references import ArcLengthPath, circle, lemniscate, waypoints_from_csv
from ..control.runaway import RunawayGuard
from ..control.script import CommandScript
from ..errors import UserError
from ..learning.model import CellbotModel
from ..learning.online import OnlineLearner
from ..output_paths import check_output
from ..rig import RigConfig
from ..settings import ControlSettings
from ..settings_file import check_bounds, default_of, setting
from .experiment import (
    ContouringPolicy,
    Experiment,
    GotoPolicy,
    Policy,
    RecentringScriptPolicy,
    ScriptPolicy,
    TrackingPolicy,
    run_experiment,
    wait_until_seen,
)
from .recentring import RecentringSettings
from .runlog import RunLog
from .session import RigSession

Progress = Callable[[int, int], None]
MAX_TRACK_S = 3600.0  # a tracking job longer than this is refused (a typo in --speed or --size)
log_warning = logging.getLogger(__name__).warning
CONTOURING = (
    "contouring"  # track job mode: path following (cellbot.control.contouring) instead of an MPC mode
)


@dataclass(frozen=True)
class PathSpec:
    """Which reference to track: a named shape (size in um) or a CSV of waypoints, at a speed."""

    name: str = setting("lemniscate", "lemniscate, circle, or a CSV of x_um,y_um waypoints")
    size_um: float = setting(120.0, "lemniscate half width, circle radius (um)", above=0.0)
    speed_um_s: float = setting(15.0, "reference speed (um/s)", above=0.0)
    laps: int = setting(
        1, "times round a closed path (lemniscate, circle); an open one is held at its end", minimum=1
    )

    def __post_init__(self) -> None:
        check_bounds(self)

    def build(
        self, start_um: np.ndarray | None, workspace=None, *, stand_in_speed: bool = False
    ) -> ArcLengthPath:
        """The path placed so that it starts where the cellbot is (None: not known yet); refused
        (UserError) when it does not fit the workspace (rig file [workspace]), leaves it from the
        start, or takes longer than MAX_TRACK_S (not judged at a `stand_in_speed`: `--speed auto`
        picks the speed from this path, and that path is judged)."""
        start = np.zeros(2) if start_um is None else np.asarray(start_um, dtype=float)
        try:
            if self.name == "lemniscate":
                path = lemniscate(self.size_um, self.speed_um_s, center_um=start - (self.size_um, 0.0))
            elif self.name == "circle":
                path = circle(self.size_um, self.speed_um_s, center_um=start - (self.size_um, 0.0))
            else:
                csv = waypoints_from_csv(self.name, self.speed_um_s)
                path = ArcLengthPath(csv.points_um - csv.points_um[0] + start, self.speed_um_s)
        except ValueError as exc:
            message = str(exc)
            raise UserError(message if self.name in message else f"--path {self.name}: {message}") from None
        if workspace is not None:
            problem = workspace.too_small_for(path.points_um)
            if not problem and start_um is not None:
                problem = workspace.outside(path.points_um)
            if problem:
                raise UserError(
                    f"{self._described(start_um)}: {problem}; {self._smaller()} or widen the workspace"
                )
        if path.duration_s > MAX_TRACK_S and not stand_in_speed:
            raise UserError(
                f"{self._described(None)}: {path.length_um:.4g} um at {self.speed_um_s:g} um/s takes "
                f"{path.duration_s:.4g} s, more than the {MAX_TRACK_S:g} s a job may run; raise --speed "
                f"or {self._smaller()}"
            )
        return path

    def _described(self, start_um) -> str:
        size = f" (size {self.size_um:g} um)" if self.name in ("lemniscate", "circle") else ""
        where = "" if start_um is None else f" from the cellbot at ({start_um[0]:.0f}, {start_um[1]:.0f}) um"
        return f"path {self.name}{size}{where}"

    def _smaller(self) -> str:
        return (
            "make it smaller (--size)"
            if self.name in ("lemniscate", "circle")
            else "move its waypoints closer"
        )


@dataclass(frozen=True)
class JobSpec:
    kind: Literal["circular", "track", "goto"]
    log_path: str
    sweeps: int = setting(
        3, "circular: heading sweeps per frequency (20 at 5 Hz f_max: 27 min)", minimum=1, maximum=20
    )
    steps_per_sweep: int = setting(
        160, "circular: control periods per heading sweep", minimum=8, maximum=10000
    )
    recentring: RecentringSettings = field(default_factory=RecentringSettings)  # circular: between sweeps
    model_path: str = ""  # track: model file
    # track: MPC mode ([control] mode's default); "none" is the naive MPC on the linear calibration; CONTOURING
    mode: str = default_of(ControlSettings, "mode")
    online: bool = (
        False  # track: learn the GP during the run (cellbot.learning.online), model saved beside the log
    )
    path: PathSpec = field(default_factory=PathSpec)
    # track: a speed no direction reaches is warned of, not refused (controllers compared at such a speed:
    # `cellbot track --allow-infeasible`, `cellbot demo --allow-infeasible`, the campaign)
    allow_infeasible: bool = False
    name: str = ""
    owner: str = ""  # the client's token (bus_session.CLIENT_TOKENS): the job aborts when it vanishes
    goal_um: tuple[float, float] | None = None  # goto: where to, stage frame; path.speed_um_s is the speed
    obstacles_file: str = ""  # goto: keep-out zones (cellbot.control.obstacle_files); empty: none
    # goto: more keep-out circles (x_um, y_um, radius_um) besides the file's: the dashboard's zones, or any source
    keep_out: tuple[tuple[float, float, float], ...] = ()
    # goto: the chance constraints' probability; None: the rig file's [control] keep_out_probability
    keep_out_probability: float | None = None

    def __post_init__(self) -> None:
        check_bounds(self)

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> JobSpec:
        data = json.loads(text)
        return cls(
            **{
                **data,
                "path": PathSpec(**data.get("path", {})),
                "recentring": RecentringSettings(**data.get("recentring", {})),
                "goal_um": None if data.get("goal_um") is None else tuple(data["goal_um"]),
                "keep_out": tuple(tuple(c) for c in data.get("keep_out", ())),
            }
        )


def check_job(
    spec: JobSpec, rig: RigConfig, *, margin: float = MARGIN, speed_auto: bool = False, warn: bool = True
) -> Schedule | None:
    """Refuse (CellbotError, naming the file or option) a job that could not run to its end, before
    anything moves: its log path, model and path, where the cellbot's start does not matter. A track
    job's schedule (its path at its speed against the model's top speeds, `--speed auto`'s speed at
    `margin`) is returned: a speed no direction reaches is refused (path following, which slows down,
    is only warned), a path too fast somewhere warned of.
    `speed_auto`: the path's speed is a stand-in, judged neither for these nor for its duration (the
    job with the speed it picks is checked again). `warn` False: refuse, but leave the warnings to the
    check the executor makes of the same job (the CLI when the job runs in its own process)."""
    check_output(spec.log_path, option="run log", force=True)
    if spec.kind == "goto":
        goal_of(spec)
        CellbotModel.load(spec.model_path)
        goto_workspace(spec, rig)
    if spec.kind != "track":
        return None
    model = CellbotModel.load(spec.model_path)
    path = spec.path.build(None, rig.workspace, stand_in_speed=speed_auto)
    schedule = path_schedule(path.points_um, spec.path.speed_um_s, model, rig.control.f_max_hz, margin)
    speed, speeds = spec.path.speed_um_s, schedule.speeds
    if speed_auto:
        return schedule
    if not schedule.reachable:
        message = (
            f"--speed {speed:g} um/s: the model reaches at most {speeds.fastest_um_s:.1f} um/s (at "
            f"{speeds.f_max_hz:g} Hz) in any direction"
        )
        if spec.mode == CONTOURING:
            warning = f"{message}: path following goes along the path as fast as the cellbot can"
        elif spec.allow_infeasible:
            warning = f"{message}: tracking anyway (the cellbot falls behind all the way)"
        else:
            raise UserError(
                f"{message}; track at {schedule.auto_speed_um_s:.1f} um/s or less (or --allow-infeasible)"
            )
        if warn:
            log_warning(warning)
    elif schedule.problem is not None and warn:
        log_warning(
            f"--speed {speed:g} um/s: {schedule.problem.message()}: the cellbot will fall behind there"
        )
    return schedule


def path_schedule(
    points_um: np.ndarray, speed_um_s: float, model, f_max_hz: float, margin: float = MARGIN
) -> Schedule:
    """A polyline at a speed judged against the model's top speeds on this rig's frequency disk (the
    rig's f_max, no more than the model was trained on): the one feasibility check of a path."""
    f = frequency_limit(f_max_hz, model_hz=model.f_max_hz).hz
    return check_schedule(points_um, speed_um_s, top_speeds(model, f), margin)


def goal_of(spec: JobSpec) -> tuple[float, float]:
    """A goto job's goal; a job without one is refused before anything moves."""
    if spec.goal_um is None:
        raise UserError("a goto job needs goal_um: where to, in the stage frame (um)")
    return spec.goal_um


def goto_workspace(spec: JobSpec, rig: RigConfig) -> Workspace:
    """Where a goto job may take the cellbot: the rig's [workspace] walls, less the obstacle file's zones
    and the job's own keep-out circles, each grown by the cellbot's radius; UserError on a bad one."""
    cfg = rig.control
    try:
        circles, polygons = load_obstacles(spec.obstacles_file) if spec.obstacles_file else ((), ())
        circles += keep_out_circles(spec.keep_out)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    walls = (rig.workspace.x_um[0], rig.workspace.y_um[0], rig.workspace.x_um[1], rig.workspace.y_um[1])
    probability = cfg.keep_out_probability if spec.keep_out_probability is None else spec.keep_out_probability
    return Workspace(walls, circles, polygons, robot_radius_um=cfg.robot_radius_um, probability=probability)


def build_experiment(spec: JobSpec, rig: RigConfig, start_um: np.ndarray) -> Experiment:
    """The experiment a job describes, on this rig, starting where the cellbot is."""
    cfg = rig.control
    metadata = {
        "kind": spec.kind,
        "rig": rig.name,
        "name": spec.name or Path(spec.log_path).stem,
        "dt_s": cfg.dt_s,
    }
    log = RunLog(metadata=metadata, path=Path(spec.log_path))
    if spec.kind == "circular":
        script = CommandScript.circular(
            cfg.f_max_hz, cfg.amplitude, cfg.dt_s, steps_per_sweep=spec.steps_per_sweep, sweeps=spec.sweeps
        )
        played = ScriptPolicy(script, cfg.dt_s)
        policy: Policy = played
        if spec.recentring.enabled:
            policy = RecentringScriptPolicy(played, log, spec.recentring, cfg.f_max_hz, cfg.amplitude)
        metadata.update(recentring=asdict(spec.recentring))
    elif spec.kind == "track":
        model = CellbotModel.load(spec.model_path)
        if spec.mode == "none":
            model = model.linear_only()
        if spec.online and not model.has_gp:
            raise UserError(
                "online learning needs a model with a GP; the naive MPC (--no-gp) has none: "
                "track with --no-online"
            )
        learner = OnlineLearner(model) if spec.online else None
        steered = learner.model if learner else model  # online: the model the learner updates in place
        path = spec.path.build(start_um, rig.workspace)
        if spec.mode == CONTOURING:  # path following, the disturbance by the rig file's [control] mode
            config = MpcConfig.from_settings(cfg, rig=rig.name)
            try:
                policy = ContouringPolicy(ContouringController(config, steered, path, laps=spec.path.laps))
            except ValueError as exc:
                raise UserError(f"{spec.model_path}: {exc}") from None
        else:
            config = replace(MpcConfig.from_settings(cfg, rig=rig.name), mode=spec.mode)
            try:
                controller = MpcController(config, steered)
            except ValueError as exc:
                raise UserError(f"{spec.model_path}: {exc}") from None
            guard = RunawayGuard(rig.safety.runaway_distance_um, rig.safety.runaway_away_s, cfg.dt_s)
            policy = TrackingPolicy(controller, path, laps=spec.path.laps, guard=guard)
        metadata.update(
            mode=spec.mode,
            path=spec.path.name,
            speed_um_s=spec.path.speed_um_s,
            size_um=spec.path.size_um,
            laps=spec.path.laps,
            model=spec.model_path,
            model_has_gp=model.has_gp,
            online=spec.online,
        )
        return Experiment(policy, log, vision_lost_frames=rig.safety.vision_lost_frames, learner=learner)
    elif spec.kind == "goto":
        goal = goal_of(spec)
        model = CellbotModel.load(spec.model_path)
        workspace = goto_workspace(spec, rig)
        config = replace(MpcConfig.from_settings(cfg, rig=rig.name), mode=spec.mode)
        policy = GotoPolicy(
            ConstrainedController(config, model, workspace), goal, start_um, spec.path.speed_um_s
        )
        metadata.update(
            mode=spec.mode,
            goal_um=list(goal),
            obstacles=spec.obstacles_file,
            keep_out=[list(c) for c in spec.keep_out],
            keep_out_probability=workspace.probability,
            speed_um_s=spec.path.speed_um_s,
            model=spec.model_path,
        )
    else:
        raise ValueError(f"unknown job kind {spec.kind!r}; use circular, track or goto")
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
        check_job(spec, self.rig)
        experiment = build_experiment(spec, self.rig, wait_until_seen(self.session).position_um)
        return run_experiment(self.session, experiment, on_period)
