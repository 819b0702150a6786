"""One experiment, period by period, and the policies it can play.

An `Experiment` asks its policy for a command at the start of each control
period and logs the period. Whatever the policy says, it turns the field off
when the cellbot has been lost for `vision_lost_frames` periods, and ends the
run with the field off when the policy says stop (the tracking policy's runaway
guard), its reason kept in `stopped` and in the run log's metadata. It runs in
two places with the same code: `run_experiment` drives a RigSession in a
loop (lockstep simulation), and the controller node steps it on the live bus
(`cellbot up`), one period per control tick. A policy's `periods` may grow
while it plays (re-centring phases add periods); the experiment is done when
the policy's periods have passed.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, cast

import numpy as np

from ..control.command import FieldCommand
from ..control.constrained import ConstrainedController
from ..control.contouring import ContouringController
from ..control.controller import MpcController
from ..control.planner import plan_path
from ..control.references import ArcLengthPath
from ..control.runaway import RunawayGuard
from ..control.script import CommandScript
from ..errors import DataError, GuardStop
from ..learning.model import CellbotModel
from ..learning.online import OnlineLearner
from .recentring import RecentringController, RecentringSettings
from .runlog import RunLog
from .session import Observation, RigSession

log_warning = logging.getLogger(__name__).warning

# path following whose progress gains less than STALL_UM in STALL_S has stalled (a cellbot stuck to the
# surface): the run stops, field off, saying so
STALL_S = 10.0
STALL_UM = 1.0
ARRIVE_UM = 2.0  # a path-following run is done once the cellbot is this close to the path's end, or past it
END_WINDOW_UM = 30.0  # the stretch of path either side of its end that the cellbot is projected onto
SIGHTING_S = 1.0  # a re-centring decision at a break whose frame was dropped goes by a sighting this recent


@dataclass(frozen=True)
class Plan:
    """A policy's decision for one period: the command, the position it aims at, and whether the
    period re-centres the cellbot (logged so that learning can tell such periods apart)."""

    command: FieldCommand
    reference_um: np.ndarray | None = None
    recentring: bool = False
    stop: str = ""  # why the run must end now, field off (a guard tripped)


class Policy(Protocol):
    @property
    def periods(self) -> int:
        """How many control periods the run lasts."""

    def command(self, obs: Observation, k: int) -> Plan:
        """The plan for period k."""


@dataclass
class ScriptPolicy:
    """Plays a command script (circular training), one step per control period."""

    script: CommandScript
    dt_s: float

    @property
    def periods(self) -> int:
        return self._period_at(self.script.duration_s)

    @property
    def break_periods(self) -> tuple[int, ...]:
        """Periods before which the script may pause (its breaks), in order."""
        return tuple(self._period_at(t) for t in self.script.breaks_s)

    def command(self, obs: Observation, k: int) -> Plan:
        step = self.script.at((k + 0.5) * self.dt_s)
        if step is None:
            return Plan(FieldCommand.field_off())
        return Plan(FieldCommand(step.frequency_hz, step.heading_rad, step.amplitude))

    def _period_at(self, t_s: float) -> int:
        return int(math.ceil(t_s / self.dt_s - 1e-9))


class RecentringScriptPolicy:
    """A script whose breaks may each be preceded by a re-centring phase (see recentring.py).

    At a break, the actuation is fitted on the run log's samples so far and the coming
    part of the script is predicted from where the cellbot is; a phase starts when the cellbot
    is, or would get, farther than the radius from where it was first seen. `periods` counts
    the script's periods plus those spent re-centring so far.
    """

    def __init__(
        self,
        script: ScriptPolicy,
        log: RunLog,
        settings: RecentringSettings,
        f_max_hz: float,
        amplitude: float,
    ):
        self.script = script
        self.log = log
        self.settings = settings
        self.f_max_hz = f_max_hz
        self.amplitude = amplitude
        self.recentring_periods = 0
        self._breaks = script.break_periods
        self._start_um: np.ndarray | None = None
        self._seen: tuple[int, np.ndarray] | None = None  # the last period the cellbot was seen, and where
        self._phase: RecentringController | None = None
        self._phase_periods = 0
        self._may_interrupt = True  # a sweep may pause for a phase until one gives up, then until the break

    @property
    def periods(self) -> int:
        return self.script.periods + self.recentring_periods

    def command(self, obs: Observation, k: int) -> Plan:
        if obs.found:
            self._seen = (k, np.array(obs.position_um, dtype=float))
            if self._start_um is None:
                self._start_um = self._seen[1]
        k_script = k - self.recentring_periods
        if self._phase is None and k_script in self._breaks:
            self._may_interrupt = True
            self._phase = self._phase_needed(obs, k, k_script)
        elif self._phase is None and self._start_um is not None and self._leaving(obs, self._start_um):
            self._phase = self._fitted_controller(self._start_um, k_script)
            self._may_interrupt = self._phase is not None  # no calibration yet: not again before the break
        if self._phase is not None:
            plan = self._recentre(obs, self._phase)
            if plan is not None:
                self.recentring_periods += 1
                self._phase_periods += 1
                return plan
            self._phase = None
        self._phase_periods = 0
        return self.script.command(obs, k_script)

    def _phase_needed(self, obs: Observation, k: int, k_script: int) -> RecentringController | None:
        """A controller for a re-centring phase before the script's period k_script, or None. A frame
        dropped at the break does not skip the decision (at 10 % drops one break in ten, and a flow then
        carried the cellbot out of view in the sweep after): it goes by the last sighting, if recent."""
        if (
            self._start_um is None
            or self._seen is None
            or (k - self._seen[0]) * self.script.dt_s > SIGHTING_S
        ):
            return None
        position_um = self._seen[1]
        controller = self._fitted_controller(self._start_um, k_script)
        if controller is None:
            return None
        coming = [
            self.script.command(obs, j).command.control for j in range(k_script, self._next_break(k_script))
        ]
        path = controller.predict_path(position_um, np.array(coming), self.script.dt_s)
        farthest = max([controller.distance_um(position_um), *map(controller.distance_um, path)])
        return controller if farthest > self.settings.radius_um else None

    def _leaving(self, obs: Observation, start_um: np.ndarray) -> bool:
        """In a sweep, the cellbot is about to leave the view: the break's prediction missed (a linear
        calibration knows no step-out, and a flow then wins), so the sweep pauses for a phase at once."""
        distance_um = float(np.hypot(*(np.asarray(obs.position_um) - start_um)))
        return self._may_interrupt and obs.found and distance_um > self.settings.interrupt_radius_um

    def _fitted_controller(self, start_um: np.ndarray, k_script: int) -> RecentringController | None:
        """A re-centring controller on the actuation the samples so far show, or None (and a warning)."""
        controller = RecentringController(start_um, self.settings.gain_per_s, self.f_max_hz)
        try:
            data = self.log.to_dataset()
            controller.fit(data.command, data.velocity)
        except DataError as exc:
            log_warning(f"circular training: no re-centring before period {k_script} ({exc})")
            return None
        return controller

    def _recentre(self, obs: Observation, controller: RecentringController) -> Plan | None:
        """This period's re-centring plan; None once the phase is over (arrived or out of time)."""
        if obs.found and controller.distance_um(obs.position_um) <= self.settings.tolerance_um:
            return None
        if self._phase_periods * self.script.dt_s >= self.settings.max_s:
            self._may_interrupt = False
            log_warning(
                f"circular training: re-centring gave up after {self.settings.max_s:g} s, "
                f"{controller.distance_um(obs.position_um):.0f} um from the start; the sweeps go on"
            )
            return None
        if not obs.found:  # never drive blind; the vision-lost rule turns the field off if it lasts
            return Plan(FieldCommand.field_off(), controller.target_um, recentring=True)
        command = FieldCommand.from_control(controller.control(obs.position_um), self.amplitude)
        return Plan(command, controller.target_um, recentring=True)

    def _next_break(self, k_script: int) -> int:
        return next((b for b in self._breaks if b > k_script), self.script.periods)


@dataclass
class TrackingPolicy:
    """MPC along a path, `laps` times round: the horizon's references are the path's next N samples, on a
    schedule that starts when the first command sent moves the bot (`start_s`, the controller's dead time;
    before, the reference waits at the path's start: no controller can follow it sooner, and a schedule
    that left at once gave every controller the same error there, up to the path's speed times the lag:
    the largest of the run in 9 and 10 of 50 default runs on seeds 1 and 2); the runaway guard stops the run
    when the cellbot leaves the reference against the model's prediction."""

    controller: MpcController
    path: ArcLengthPath
    laps: int = 1
    guard: RunawayGuard | None = None

    def __post_init__(self) -> None:
        self.start_s = self.controller.lead_periods * self.controller.config.dt_s

    @property
    def periods(self) -> int:
        return int(math.ceil((self.laps * self.path.duration_s + self.start_s) / self.controller.config.dt_s))

    def command(self, obs: Observation, k: int):
        cfg = self.controller.config
        t_s = k * cfg.dt_s - self.start_s
        result = self.controller.step(obs.position_um, self.path.horizon(t_s, cfg.dt_s, cfg.horizon))
        reference = self.path.position(t_s)
        if self.guard is not None:
            model = cast(CellbotModel, self.controller.model)  # the learned model (jobs.py builds it)
            predicted = model.predict_velocity(result.command.control[None])[0][0]
            stop = self.guard.check(obs.position_um if obs.found else None, reference, predicted)
            if stop:
                return Plan(FieldCommand.field_off(), reference, stop=stop)
        return Plan(result.command, reference)


class ContouringPolicy:
    """Path following (the controller's laps): the controller chooses its own progress along the path, and
    the run lasts until that progress has reached the end and the cellbot has too (within ARRIVE_UM of it,
    or past it along the path: a closed path's progress runs on through its end; or
    STALL_S after its progress did), however much slower than the schedule it is (`periods` grows while it
    plays); it stops (field off, saying why) when the progress stalls before the end, less than STALL_UM in
    STALL_S. The logged reference is the schedule's point, held at the schedule's end once that is over, so
    time-indexed errors compare with TrackingPolicy's."""

    def __init__(self, controller: ContouringController):
        self.controller = controller
        dt = controller.config.dt_s
        self._schedule_s = controller.end_um / controller.path.speed_um_s
        self._end_arcs = controller.end_um + np.linspace(-END_WINDOW_UM, END_WINDOW_UM, 241)
        self._end_points = controller.path.at_arc(self._end_arcs)[0]
        self.periods = int(math.ceil(self._schedule_s / dt))
        self._recent: deque[tuple[float, bool]] = deque(maxlen=int(math.ceil(STALL_S / dt)) + 1)
        self._progress_ended_k: int | None = None

    def command(self, obs: Observation, k: int) -> Plan:
        controller = self.controller
        path, dt = controller.path, controller.config.dt_s
        reference = path.position(min(k * dt, self._schedule_s))
        if controller.end_um - controller.progress_um <= path.speed_um_s * dt:  # within a period of the end
            if self._progress_ended_k is None:
                self._progress_ended_k = k
            near = obs.found and self._arrived(np.asarray(obs.position_um, dtype=float))
            if near or (k - self._progress_ended_k) * dt >= STALL_S:
                self.periods = k + 1
                return Plan(FieldCommand.field_off(), reference)
        else:
            self._recent.append((controller.progress_um, obs.found))
            if (
                len(self._recent) == self._recent.maxlen
                and self._recent[-1][0] - self._recent[0][0] < STALL_UM
            ):
                unseen = sum(not found for _, found in self._recent)
                why = (
                    f"the cellbot was not seen in {unseen} of its {len(self._recent)} periods (out of view?)"
                    if 2 * unseen > len(self._recent)
                    else "is the cellbot stuck?"
                )
                return Plan(
                    FieldCommand.field_off(),
                    reference,
                    stop=f"path following gained less than {STALL_UM:g} um along the path in {STALL_S:g} s "
                    f"({self._recent[-1][0]:.1f} of {controller.end_um:.1f} um): {why}",
                )
        result = controller.step(obs.position_um)
        self.periods = max(self.periods, k + 2)  # on until the path is done
        return Plan(result.command, reference)

    def _arrived(self, position_um: np.ndarray) -> bool:
        """Within ARRIVE_UM of the path's end, or past it: its nearest point on the stretch END_WINDOW_UM
        either side of the end is beyond the end (an open path's end point counts as beyond)."""
        distance = np.hypot(*(self._end_points - position_um).T)
        nearest = int(np.argmin(distance))
        return distance[len(distance) // 2] <= ARRIVE_UM or self._end_arcs[nearest] >= self.controller.end_um


class GotoPolicy:
    """To a goal among obstacles: plan a collision-free path from where the cellbot is, track it with
    the constrained MPC at `speed_um_s`, plan again from where it is when it strays more than
    `replan_um` from the path; done (field off) within `tolerance_um` of the goal, or after `max_s`."""

    def __init__(
        self,
        controller: ConstrainedController,
        goal_um,
        start_um,
        speed_um_s: float,
        *,
        tolerance_um: float = 5.0,
        replan_um: float = 10.0,
        max_s: float = 300.0,
    ):
        self.controller = controller
        self.goal_um = np.asarray(goal_um, dtype=float)
        self.speed_um_s = speed_um_s
        self.tolerance_um, self.replan_um = tolerance_um, replan_um
        self.periods = int(math.ceil(max_s / controller.config.dt_s))
        self.replans = 0
        self._plan(np.asarray(start_um, dtype=float), 0)  # a PlanningError here: before anything moved

    def _plan(self, position_um: np.ndarray, k: int) -> None:
        self.path = ArcLengthPath(
            plan_path(position_um, self.goal_um, self.controller.workspace), self.speed_um_s
        )
        self._since, self.replans = k, self.replans + (k > 0)

    def command(self, obs: Observation, k: int) -> Plan:
        if not obs.found:  # a dropped frame: on along the last plan a few periods (field off, a flow could
            # carry the cellbot into a cell), then field off; the vision-lost rule stops the run if it lasts
            return Plan(self.controller.coast().command, self.goal_um)
        p = np.asarray(obs.position_um, dtype=float)
        if np.hypot(*(p - self.goal_um)) <= self.tolerance_um:
            self.periods = k + 1
            return Plan(FieldCommand.field_off(), self.goal_um)
        dt = self.controller.config.dt_s
        t_s = (k - self._since) * dt
        if np.hypot(*(p - self.path.position(t_s))) > self.replan_um:
            self._plan(p, k)
            t_s = 0.0
        result = self.controller.step(p, self.path.horizon(t_s, dt, self.controller.config.horizon))
        return Plan(result.command, self.path.position(t_s))


class Experiment:
    """A policy played for its periods, with the vision-lost rule and a run log.

    With a `learner` (online learning), each period's observation first completes a velocity sample
    the learner may add to the model the policy's controller uses; at the end the run log's metadata
    says what it learned and refused, and the updated model is saved beside the run log
    (`online_model_path`)."""

    def __init__(
        self, policy: Policy, log: RunLog, *, vision_lost_frames: int, learner: OnlineLearner | None = None
    ):
        self.policy = policy
        self.log = log
        self.vision_lost_frames = vision_lost_frames
        self.learner = learner
        self.k = 0
        self._lost = 0
        self._applied_u: np.ndarray | None = None  # the control of the period before
        self.reference_um = np.array([math.nan, math.nan])  # the last period's reference (NaN: none)
        self.stopped = ""

    @property
    def periods(self) -> int:
        return self.policy.periods

    @property
    def done(self) -> bool:
        return bool(self.stopped) or self.k >= self.policy.periods

    def step(self, obs: Observation) -> FieldCommand:
        """The command for the period starting with `obs` (field off once done)."""
        if self.done:
            return FieldCommand.field_off()
        self._lost = 0 if obs.found else self._lost + 1
        if self.learner is not None:
            self.learner.observe(obs.t_s, obs.position_um if obs.found else None, self._applied_u)
        plan = self.policy.command(obs, self.k)
        command = FieldCommand.field_off() if self._lost >= self.vision_lost_frames else plan.command
        self._applied_u = command.control
        self.log.append(obs, command, plan.reference_um, recentring=plan.recentring)
        if plan.reference_um is not None:
            self.reference_um = np.asarray(plan.reference_um, dtype=float)
        self.k += 1
        if plan.stop:
            self.stopped = plan.stop
            self.log.metadata["stopped"] = plan.stop
        return command

    def learning_progress(self) -> dict:
        """Online learning so far, as JobStatus carries it: on or off, samples learned, held-back error."""
        learner = self.learner
        if learner is None:
            return {"online": False}
        error = learner.holdout_mae[-1] if learner.holdout_mae else math.nan
        return {"online": True, "learned": learner.counts["learned"], "model_error_um_s": float(error)}

    def finish(self) -> RunLog:
        if self.learner is not None:
            self.log.metadata["online"] = self.learner.report()
            if self.log.path is not None:
                self.learner.updated_model(self.log.metadata.get("name", "run")).save(
                    online_model_path(self.log.path)
                )
        if self.log.path is not None:
            self.log.save(self.log.path)
        return self.log


def online_model_path(log_path: str | Path) -> Path:
    """Where a run with online learning leaves its updated model: beside the run log, `<log>.model.npz`."""
    path = Path(log_path)
    return path.with_name(f"{path.name.removesuffix('.npz')}.model.npz")


def wait_until_seen(session: RigSession, timeout_s: float = 2.0) -> Observation:
    """The first observation with the cellbot found, the field off meanwhile (a camera may drop the first
    frames); DataError after `timeout_s` without it, since a job must start where the cellbot is."""
    obs = session.observe()
    waited = 0
    while not obs.found:
        if waited * session.dt_s >= timeout_s:
            raise DataError(
                f"the cellbot was not seen for {timeout_s:g} s; bring it into view and focus, "
                "then start the job again"
            )
        session.apply(FieldCommand.field_off())
        obs = session.tick()
        waited += 1
    return obs


def run_experiment(
    session: RigSession, experiment: Experiment, on_period: Callable[[int, int], None] | None = None
) -> RunLog:
    """Play the experiment on the session; the field is off at the end, also on an exception or Ctrl-C.
    A run a guard stopped raises GuardStop once its log is saved."""
    obs = session.observe()
    try:
        while not experiment.done:
            session.apply(experiment.step(obs))
            obs = session.tick()
            if on_period is not None:
                on_period(experiment.k, experiment.periods)
    finally:
        session.apply(FieldCommand.field_off())
        experiment.finish()
    if experiment.stopped:
        raise GuardStop(f"{experiment.stopped} (the run so far is in {experiment.log.path})")
    return experiment.log
