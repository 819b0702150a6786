"""The controller node: one FieldCommand every control period (control.dt_s).

Two modes, chosen in the rig file's [control] section:
- closed loop (default): the MPC core (cellbot.control.MpcController) with the
  learned model in `control.model`, on the newest RobotState. References come
  from ReferencePoint messages on the bus (topic `reference`): the newest point
  is held over the whole horizon, so whoever publishes them (a path player, an
  operator's click, a test) owns the timing of the path. Without a model file
  the node refuses to start; without a valid state or any reference it
  commands field off and says why.
- scripted (`control.script` set): plays a command script, no model needed.
  "circular" is circular training (f = 1 .. floor(f_max) Hz, the heading sweeping
  0 .. 2 pi in 160 steps of dt_s, three sweeps per frequency, like the lab's
  recording); otherwise a script TOML (see CommandScript.load). The script's
  clock pauses while the supervisor holds the field off, so no step is lost.
"""

from __future__ import annotations

import time

import numpy as np

from ..bus.messages import FieldCommand, ReferencePoint, RobotState, SupervisorStatus
from ..control.script import CommandScript, script_for
from .base import Node

STATE_MAX_AGE_S = 0.5  # an older state is not a measurement of now


class ControllerNode(Node):
    NAME = "controller"

    def __init__(self, rig, bus, *, clock=time.monotonic):
        super().__init__(rig, bus)
        from ..cli import UserError

        self.clock = clock
        cfg = rig.control
        where = f"{rig.source or 'rig file'} [control]"
        self.script: CommandScript | None = None
        self.mpc = None
        try:
            if cfg.script:
                self.script = script_for(cfg)
            else:
                self.mpc = _closed_loop_controller(rig, where)
        except ValueError as exc:
            raise UserError(str(exc)) from None
        self.period_s = cfg.dt_s
        self._horizon = cfg.horizon

    def setup(self) -> None:
        self.commands = self.bus.publisher(FieldCommand)
        self.states = self.bus.subscribe(RobotState, newest_only=True)
        self.references = self.bus.subscribe(ReferencePoint, newest_only=True)
        self.supervisor = self.bus.subscribe(SupervisorStatus, newest_only=True)
        self._state: RobotState | None = None
        self._reference: ReferencePoint | None = None
        self._held = False
        self._script_s = 0.0
        self._next_s = self._tick_s = self.clock()

    def step(self) -> None:
        self.stopping.wait(max(0.0, self._next_s - self.clock()))
        now = self.clock()
        self._next_s = max(self._next_s + self.period_s, now)
        status = self.supervisor.get(0)
        if status is not None:
            self._held = status.safe
        self._state = self.states.get(0) or self._state
        self._reference = self.references.get(0) or self._reference
        if self.script is not None:
            if not self._held:
                self._script_s += now - self._tick_s
            self._tick_s = now
            self.commands.put(self._scripted())
        else:
            self.commands.put(self._closed_loop(time.monotonic_ns()))

    def teardown(self) -> None:
        self.commands.put(FieldCommand(stop=True, source=self.NAME, reason="controller shutting down"))

    def _scripted(self) -> FieldCommand:
        step = self.script.at(self._script_s)
        if step is None:
            self.detail = "script finished"
            return FieldCommand(stop=True, source=self.NAME, reason="script finished")
        self.detail = f"script {self._script_s:.1f} / {self.script.duration_s:.1f} s"
        return FieldCommand(frequency_hz=step.frequency_hz, heading_rad=step.heading_rad, amplitude=step.amplitude,
                            stop=False, source=self.NAME, reason="script")  # fmt: skip

    def _closed_loop(self, now_ns: int) -> FieldCommand:
        state, reference = self._state, self._reference
        reason = ""
        if state is None or not state.valid:
            reason = "no valid robot state"
        elif (now_ns - state.t_ns) * 1e-9 > STATE_MAX_AGE_S:
            reason = f"robot state is {(now_ns - state.t_ns) * 1e-9:.2f} s old"
        elif reference is None:
            reason = "no reference point yet (publish ReferencePoint on the reference topic)"
        if reason:
            self.detail = reason
            return FieldCommand(stop=True, source=self.NAME, reason=reason)
        refs = np.repeat([[reference.x_um, reference.y_um]], self._horizon, axis=0)
        result = self.mpc.step(np.array([state.x_um, state.y_um]), refs)
        command = result.command
        self.detail = result.reason or f"{1e3 * result.solve_time_s:.2f} ms"
        if command.is_field_off:
            return FieldCommand(stop=True, source=self.NAME, reason=result.reason or "controller: field off")
        return FieldCommand(frequency_hz=command.frequency_hz, heading_rad=command.heading_rad,
                            amplitude=command.amplitude, stop=False, source=self.NAME, reason="mpc")  # fmt: skip


def _closed_loop_controller(rig, where: str):
    """The MPC with the rig's learned model; ValueError saying what to do when there is none."""
    cfg = rig.control
    if not cfg.model:
        raise ValueError(f"{where}: model is empty; closed-loop control needs a learned model. Record circular "
                         "training first (control.script = \"circular\"), learn a model, and set control.model")  # fmt: skip
    from ..control import MpcConfig, MpcController
    from ..learning.model import CellbotModel

    try:
        model = CellbotModel.load(cfg.model)
    except (OSError, ValueError) as exc:
        raise ValueError(f"{where}: cannot load model {cfg.model} ({exc})") from None
    config = MpcConfig.from_settings(cfg, rig=rig.name, source=where)
    return MpcController(config, model)
