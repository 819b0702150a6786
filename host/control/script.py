"""Command scripts: timed sequences of rolling commands played without feedback.

Circular training (the paper's learning phase) is one: every f = 1 .. floor(f_max)
Hz with the heading swept once round in 160 steps, three sweeps per frequency, like
the lab's recording, but in alternate directions. Others come from a script TOML (see `CommandScript.load`).

A script may name breaks: times between its steps where a player may pause it
and resume it later without spoiling its design (circular training: between
sweeps, where a closed-loop phase can bring a drifting cellbot back).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SCRIPT_FORMAT = "cellbot-command-script"
SCRIPT_VERSION = 1


@dataclass(frozen=True)
class ScriptStep:
    duration_s: float
    frequency_hz: float
    heading_rad: float
    amplitude: float


class CommandScript:
    """A timed sequence of rolling commands; `at(t_s)` is the step playing at script time t_s.

    `breaks` are indices of steps before which the script may be paused; `breaks_s` their start times.
    """

    def __init__(self, steps: list[ScriptStep], breaks: tuple[int, ...] = ()):
        if not steps:
            raise ValueError("a command script needs at least one step")
        if any(not 0 < b < len(steps) for b in breaks):
            raise ValueError(f"breaks must fall between steps (1 .. {len(steps) - 1}); got {breaks}")
        self.steps = list(steps)
        self.breaks = tuple(sorted(set(breaks)))
        self._ends_s = np.cumsum([s.duration_s for s in self.steps])

    @property
    def breaks_s(self) -> tuple[float, ...]:
        return tuple(float(self._ends_s[b - 1]) for b in self.breaks)

    @property
    def duration_s(self) -> float:
        return float(self._ends_s[-1])

    def at(self, t_s: float) -> ScriptStep | None:
        """The step at script time t_s, None once the script is over."""
        index = int(np.searchsorted(self._ends_s, t_s, side="right"))
        return self.steps[index] if 0 <= t_s and index < len(self.steps) else None

    @classmethod
    def circular(
        cls, f_max_hz: float, amplitude: float, step_s: float, steps_per_sweep: int = 160, sweeps: int = 3
    ) -> CommandScript:
        """Circular training: each f = 1 .. floor(f_max) Hz, heading swept once round `sweeps` times;
        a break between every two sweeps.

        Sweeps alternate in direction (the first counter-clockwise). In sweeps of one direction only,
        a command-to-motion lag is the same as a rotation of the actuation map, which the calibration
        absorbs, so the lag cannot be told from the data; a reversed sweep turns the other way."""
        frequencies = range(1, int(math.floor(f_max_hz)) + 1)
        if not frequencies:
            raise ValueError(f"f_max_hz is {f_max_hz}; circular training needs f_max_hz >= 1")
        turns = np.arange(steps_per_sweep) / steps_per_sweep
        directions = (2 * math.pi * turns, 2 * math.pi * ((-turns) % 1.0))
        steps = [
            ScriptStep(step_s, float(f), float(h), amplitude)
            for sweep, f in enumerate(f for f in frequencies for _ in range(sweeps))
            for h in directions[sweep % 2]
        ]
        return cls(steps, breaks=tuple(range(steps_per_sweep, len(steps), steps_per_sweep)))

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
            raise ValueError(
                f'{path}: not a command script; it must start with format = "{SCRIPT_FORMAT}" '
                f"and version = {SCRIPT_VERSION}"
            )
        raw_steps = table.get("step")
        if not isinstance(raw_steps, list) or not raw_steps:
            raise ValueError(
                f"{path}: no [[step]] tables; add at least one with duration_s, frequency_hz, heading_rad"
            )
        steps = []
        for i, raw in enumerate(raw_steps):
            where = f"{path}: step {i + 1}"
            unknown = set(raw) - {"duration_s", "frequency_hz", "heading_rad", "amplitude"}
            if unknown:
                raise ValueError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}")
            try:
                step = ScriptStep(
                    float(raw["duration_s"]),
                    float(raw["frequency_hz"]),
                    float(raw["heading_rad"]),
                    float(raw.get("amplitude", default_amplitude)),
                )
            except KeyError as exc:
                raise ValueError(f"{where}: missing {exc.args[0]}") from None
            except (TypeError, ValueError):
                raise ValueError(
                    f"{where}: duration_s, frequency_hz, heading_rad, amplitude must be numbers"
                ) from None
            if not (
                step.duration_s > 0
                and 0 <= step.frequency_hz <= 100
                and 0 <= step.amplitude <= 1
                and math.isfinite(step.heading_rad)
            ):
                raise ValueError(
                    f"{where}: need duration_s > 0, 0 <= frequency_hz <= 100, 0 <= amplitude <= 1"
                )
            steps.append(step)
        return cls(steps)


def script_for(settings) -> CommandScript:
    """The script `control.script` names (raises ValueError naming the problem)."""
    if settings.script == "circular":
        return CommandScript.circular(settings.f_max_hz, settings.amplitude, settings.dt_s)
    return CommandScript.load(settings.script, settings.amplitude)
