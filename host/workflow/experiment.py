"""One experiment, period by period, and the policies it can play.

An `Experiment` asks its policy for a command at the start of each control
period and logs the period. Whatever the policy says, it turns the field off
when the cellbot has been lost for `vision_lost_frames` periods. It runs in
two places with the same code: `run_experiment` drives a RigSession in a
loop (lockstep simulation), and the controller node steps it on the live bus
(`cellbot up`), one period per control tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from ..control.command import FieldCommand
from ..control.controller import MpcController
from ..control.references import ArcLengthPath
from ..control.script import CommandScript
from .runlog import RunLog
from .session import Observation, RigSession


class Policy(Protocol):
    periods: int

    def command(self, obs: Observation, k: int) -> tuple[FieldCommand, np.ndarray | None]:
        """Command for period k, and the reference position it aims at (None if none)."""


@dataclass
class ScriptPolicy:
    """Plays a command script (circular training), one step per control period."""

    script: CommandScript
    dt_s: float

    @property
    def periods(self) -> int:
        return int(math.ceil(self.script.duration_s / self.dt_s - 1e-9))

    def command(self, obs: Observation, k: int):
        step = self.script.at((k + 0.5) * self.dt_s)
        if step is None:
            return FieldCommand.field_off(), None
        return FieldCommand(step.frequency_hz, step.heading_rad, step.amplitude), None


@dataclass
class TrackingPolicy:
    """MPC along a path: the horizon's references are the path's next N samples."""

    controller: MpcController
    path: ArcLengthPath

    @property
    def periods(self) -> int:
        return int(math.ceil(self.path.duration_s / self.controller.config.dt_s))

    def command(self, obs: Observation, k: int):
        cfg = self.controller.config
        t_s = k * cfg.dt_s
        result = self.controller.step(obs.position_um, self.path.horizon(t_s, cfg.dt_s, cfg.horizon))
        return result.command, self.path.position(t_s)


class Experiment:
    """A policy played for its periods, with the vision-lost rule and a run log."""

    def __init__(self, policy: Policy, log: RunLog, *, vision_lost_frames: int):
        self.policy = policy
        self.log = log
        self.vision_lost_frames = vision_lost_frames
        self.k = 0
        self._lost = 0

    @property
    def periods(self) -> int:
        return self.policy.periods

    @property
    def done(self) -> bool:
        return self.k >= self.policy.periods

    def step(self, obs: Observation) -> FieldCommand:
        """The command for the period starting with `obs` (field off once done)."""
        if self.done:
            return FieldCommand.field_off()
        self._lost = 0 if obs.found else self._lost + 1
        command, reference = self.policy.command(obs, self.k)
        if self._lost >= self.vision_lost_frames:
            command = FieldCommand.field_off()
        self.log.append(obs, command, reference)
        self.k += 1
        return command

    def finish(self) -> RunLog:
        if self.log.path is not None:
            self.log.save(self.log.path)
        return self.log


def run_experiment(session: RigSession, experiment: Experiment,
                   on_period: Callable[[int, int], None] | None = None) -> RunLog:  # fmt: skip
    """Play the experiment on the session; the field is off at the end, also on an exception or Ctrl-C."""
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
    return experiment.log
