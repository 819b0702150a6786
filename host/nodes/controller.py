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

import math
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..bus.messages import FieldCommand, ReferencePoint, RobotState, SupervisorStatus
from .base import Node

SCRIPT_FORMAT = "cellbot-command-script"
SCRIPT_VERSION = 1
STATE_MAX_AGE_S = 0.5  # an older state is not a measurement of now


@dataclass(frozen=True)
class ScriptStep:
    duration_s: float
    frequency_hz: float
    heading_rad: float
    amplitude: float


class CommandScript:
    """A timed sequence of rolling commands; `at(t_s)` is the step playing at script time t_s."""

    def __init__(self, steps: list[ScriptStep]):
        if not steps:
            raise ValueError("a command script needs at least one step")
        self.steps = list(steps)
        self._ends_s = np.cumsum([s.duration_s for s in self.steps])

    @property
    def duration_s(self) -> float:
        return float(self._ends_s[-1])

    def at(self, t_s: float) -> ScriptStep | None:
        """The step at script time t_s, None once the script is over."""
        index = int(np.searchsorted(self._ends_s, t_s, side="right"))
        return self.steps[index] if 0 <= t_s and index < len(self.steps) else None

    @classmethod
    def circular(cls, f_max_hz: float, amplitude: float, step_s: float, steps_per_sweep: int = 160,
                 sweeps: int = 3) -> CommandScript:  # fmt: skip
        """Circular training: each f = 1 .. floor(f_max) Hz, heading swept 0 .. 2 pi `sweeps` times."""
        frequencies = range(1, int(math.floor(f_max_hz)) + 1)
        if not frequencies:
            raise ValueError(f"f_max_hz is {f_max_hz}; circular training needs f_max_hz >= 1")
        headings = 2 * math.pi * np.arange(steps_per_sweep) / steps_per_sweep
        return cls([ScriptStep(step_s, float(f), float(h), amplitude)
                    for f in frequencies for _ in range(sweeps) for h in headings])  # fmt: skip

    @classmethod
    def load(cls, path: str | Path, default_amplitude: float) -> CommandScript:
        """A script TOML: format = "cellbot-command-script", version = 1, then [[step]] tables with
        duration_s, frequency_hz, heading_rad and optionally amplitude (default: control.amplitude)."""
        path = Path(path)
        try:
            table = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path}: cannot read the command script ({exc})") from None
        if (table.get("format"), table.get("version")) != (SCRIPT_FORMAT, SCRIPT_VERSION):
            raise ValueError(f"{path}: not a command script; it must start with format = \"{SCRIPT_FORMAT}\" "
                             f"and version = {SCRIPT_VERSION}")  # fmt: skip
        raw_steps = table.get("step")
        if not isinstance(raw_steps, list) or not raw_steps:
            raise ValueError(f"{path}: no [[step]] tables; add at least one with duration_s, frequency_hz, heading_rad")
        steps = []
        for i, raw in enumerate(raw_steps):
            where = f"{path}: step {i + 1}"
            unknown = set(raw) - {"duration_s", "frequency_hz", "heading_rad", "amplitude"}
            if unknown:
                raise ValueError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}")
            try:
                step = ScriptStep(float(raw["duration_s"]), float(raw["frequency_hz"]), float(raw["heading_rad"]),
                                  float(raw.get("amplitude", default_amplitude)))  # fmt: skip
            except KeyError as exc:
                raise ValueError(f"{where}: missing {exc.args[0]}") from None
            except (TypeError, ValueError):
                raise ValueError(f"{where}: duration_s, frequency_hz, heading_rad, amplitude must be numbers") from None
            if not (step.duration_s > 0 and 0 <= step.frequency_hz <= 100 and 0 <= step.amplitude <= 1
                    and math.isfinite(step.heading_rad)):  # fmt: skip
                raise ValueError(f"{where}: need duration_s > 0, 0 <= frequency_hz <= 100, 0 <= amplitude <= 1")
            steps.append(step)
        return cls(steps)


def script_for(settings) -> CommandScript:
    """The script `control.script` names (raises ValueError naming the problem)."""
    if settings.script == "circular":
        return CommandScript.circular(settings.f_max_hz, settings.amplitude, settings.dt_s)
    return CommandScript.load(settings.script, settings.amplitude)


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
