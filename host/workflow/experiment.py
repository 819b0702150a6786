"""The control-period loop every workflow step runs, and the policies it can play.

`run_experiment` asks the policy for a command at the start of each period,
applies it, logs the period and lets it pass. Whatever the policy says, the
loop turns the field off when the cellbot has been lost for
`safety.vision_lost_frames` periods, and always at the end (also on an
exception or Ctrl-C), so an experiment never leaves the coils driven.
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


def run_experiment(session: RigSession, policy: Policy, log: RunLog, *, vision_lost_frames: int,
                   on_period: Callable[[int, int], None] | None = None) -> RunLog:  # fmt: skip
    """Run the policy for its periods on the session; the log gets one row per period."""
    obs = session.observe()
    lost = 0
    try:
        for k in range(policy.periods):
            lost = 0 if obs.found else lost + 1
            command, reference = policy.command(obs, k)
            if lost >= vision_lost_frames:
                command = FieldCommand.field_off()
            session.apply(command)
            log.append(obs, command, reference)
            obs = session.tick()
            if on_period is not None:
                on_period(k + 1, policy.periods)
    finally:
        session.apply(FieldCommand.field_off())
        if log.path is not None:
            log.save(log.path)
    return log
