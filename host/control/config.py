"""The controller's settings: one validated object, built from the rig file's [control] section.

A setting the rig file also has is its definition (cellbot.settings.ControlSettings: one
default, one bound, one doc), so one vocabulary serves both. Invalid settings fail here,
at construction, with a message naming the key and the fix, so that nothing in the
control loop has to doubt them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from ..settings import ControlSettings
from ..settings_file import default_of, same_as, setting, validate

FORMULATIONS = ("condensed", "sparse")


def _weight_matrix(value: Any, key: str, source: str) -> np.ndarray:
    """A 2x2 symmetric PSD weight from a scalar (times I), a diagonal pair or a 2x2 list."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{source}: {key} = {value!r} is not a number, a pair or a 2x2 list") from None
    if arr.ndim == 0:
        arr = arr * np.eye(2)
    elif arr.shape == (2,):
        arr = np.diag(arr)
    if arr.shape != (2, 2):
        raise ValueError(
            f"{source}: {key} has shape {arr.shape}; give a scalar, a pair [qx, qy] or a 2x2 list"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{source}: {key} = {arr.tolist()} has a non-finite entry")
    if not np.allclose(arr, arr.T, rtol=0, atol=1e-12 * max(1.0, np.abs(arr).max())):
        raise ValueError(f"{source}: {key} = {arr.tolist()} is not symmetric")
    if np.linalg.eigvalsh(arr).min() < -1e-12 * max(1.0, np.abs(arr).max()):
        raise ValueError(
            f"{source}: {key} = {arr.tolist()} is not positive semidefinite (a negative weight rewards error)"
        )
    return arr


@dataclass(frozen=True, eq=False)
class MpcConfig:
    """Settings of the tracking MPC; those the rig file's [control] also has are its definitions
    (cellbot.settings.ControlSettings: the paper's values), the others are the controller's own.

    Cost: sum over t = 1..N of gamma^(t-1) (p_t - r_t)' q (p_t - r_t), plus
    sum over t = 0..N-1 of u_t' r u_t (controls are not discounted). q and r are 2x2 weights
    here (a scalar or a pair from the rig file becomes one). mode: how the model's disturbance
    enters the prediction (see ControlSettings.mode); gp_along_horizon re-linearises at the
    previous solution for `sequential_iterations` QPs; gp_tabulated does the same from a table of the
    model's mean and Jacobian, from the previous plan and the cheapest start plan only (under 1 ms a
    step), and from every start plan and the cheapest constant plan on a grid when a plan's first command
    is at the frequency limit of a model that steps out below it, or of a bot far behind. f_max_hz is the
    rig's limit; the controller drives at most `frequency_limit` of it and the model's trained range.

    linearisation_starts: when the disturbance depends strongly on the heading, the velocity map
    is not convex in u, and a single linearisation can settle on a heading that is a poor local
    optimum and keep it (the strong_flow scenario: 9 s at 10 um/s against a 15 um/s reference,
    with an accurate model); plans from several constant starts avoid that.
    dead_time_periods: the plan starts where the commands already sent will have taken the bot
    when the command sent now starts to move it, and is compared with the reference that much later
    (interpolated between its samples; its last step extrapolated past r_N). From the model's lag
    it is the lag in periods, a fraction included: the oldest command still pending moves the bot
    for the rest of the coming period.
    """

    rig: str  # the rig this controller drives; a model learned on another rig is refused
    horizon: int = same_as(ControlSettings, "horizon")
    dt_s: float = same_as(ControlSettings, "dt_s")
    gamma: float = same_as(ControlSettings, "gamma")
    q: np.ndarray = field(default=default_of(ControlSettings, "q"))
    r: np.ndarray = field(default=default_of(ControlSettings, "r"))
    mode: str = same_as(ControlSettings, "mode")
    sequential_iterations: int = setting(
        3, "gp_along_horizon: QPs per step, each re-linearised at the last", minimum=1
    )
    linearisation_starts: int = setting(
        8,
        "gp_along_horizon: also re-linearise from this many constant plans at f_max, headings spread "
        "over the turn, keeping the plan of least cost under the model (0: the previous plan only)",
        minimum=0,
    )
    dead_time_periods: int | None = setting(
        None,
        "control periods between a command and the motion it causes (camera, actuation latency), "
        "0..horizon-1; None: the model's lag_s in periods, a fraction included",
        minimum=0,
    )
    disk_sides: int = setting(
        16,
        "sides of the polygon inscribed in the disk |u| <= f_max, a multiple of 4 (16 keeps 98 % of f_max)",
        minimum=4,
    )
    formulation: str = setting(
        "condensed",
        "condensed (dense, controls only: fastest for short horizons) or sparse (positions kept as "
        "variables: fastest for long horizons)",
        choices=FORMULATIONS,
    )
    f_max_hz: float = same_as(ControlSettings, "f_max_hz")
    amplitude: float = same_as(ControlSettings, "amplitude")
    velocity_unit: str = setting("um/s", "the unit the model's velocities must be in (positions are um)")
    source: str = field(default="MpcConfig", repr=False)

    def __post_init__(self) -> None:
        src = self.source
        object.__setattr__(self, "q", _weight_matrix(self.q, "q", src))
        object.__setattr__(self, "r", _weight_matrix(self.r, "r", src))
        try:
            validate(self)
        except ValueError as exc:
            raise ValueError(f"{src}: {exc}") from None

    def check(self) -> None:
        """The rules across fields (validate() has checked each field's own bounds)."""
        if not isinstance(self.rig, str) or not self.rig:
            raise ValueError(f"rig must be the rig's name (a non-empty string), got {self.rig!r}")
        if self.dead_time_periods is not None and (
            isinstance(self.dead_time_periods, bool)
            or not isinstance(self.dead_time_periods, int)
            or self.dead_time_periods >= self.horizon
        ):
            raise ValueError(
                f"dead_time_periods = {self.dead_time_periods!r}; it must be an integer in "
                f"0..horizon-1 ({self.horizon - 1}), or left out to use the model's lag"
            )
        if self.disk_sides % 4:
            raise ValueError(f"disk_sides = {self.disk_sides!r}; it must be a multiple of 4")
        if not isinstance(self.velocity_unit, str) or not self.velocity_unit:
            raise ValueError(f'velocity_unit = {self.velocity_unit!r}; give the unit, e.g. "um/s"')

    @classmethod
    def from_settings(cls, settings: object, *, rig: str, source: str = "rig file [control]") -> MpcConfig:
        """From the rig file's [control] section (cellbot.settings.ControlSettings): every field of this
        class the section has; the others keep their defaults."""
        names = {f.name for f in fields(cls)} - {"rig", "source"}
        values = {name: getattr(settings, name) for name in names if hasattr(settings, name)}
        return cls(rig=rig, source=source, **values)
