"""The controller's settings: one validated object, built from the rig file's [control] section.

The names follow the rig file (cellbot.rig.ControlSettings) so one vocabulary serves
both. Invalid settings fail here, at construction, with a message naming the key
and the fix, so that nothing in the control loop has to doubt them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

MODES = ("none", "gp_constant", "gp_along_horizon", "gp_tabulated")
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
    """Settings of the tracking MPC; the defaults are the paper's values.

    Cost: sum over t = 1..N of gamma^(t-1) (p_t - r_t)' q (p_t - r_t), plus
    sum over t = 0..N-1 of u_t' r u_t (controls are not discounted).

    rig: the rig this controller drives; a model learned on another rig is refused.
    horizon: N, predicted steps. dt_s: step of the Euler model (= control period).
    q: position weight (1/um^2). r: control weight (1/Hz^2).
    mode: how the model's disturbance enters the prediction: "none" (the naive MPC
      baseline), "gp_constant" (the disturbance at the current command, held over
      the horizon: the paper), "gp_along_horizon" (evaluated along the predicted
      controls, re-linearised at the previous solution for `sequential_iterations` QPs)
      or "gp_tabulated" (the same from a table of the model's mean and Jacobian, run only
      from the previous plan and the cheapest start plan: under 1 ms a step).
    linearisation_starts: gp_along_horizon also re-linearises from this many constant plans
      at f_max, headings spread over the turn, and keeps the plan of least cost under the
      model itself (0: the previous plan only). When the disturbance depends strongly on the
      heading, the velocity map is not convex in u, and a single linearisation can settle on
      a heading that is a poor local optimum and keep it (the strong_flow scenario: 9 s at
      10 um/s against a 15 um/s reference, with an accurate model).
    dead_time_periods: control periods between a command and the motion it causes (the camera,
      the actuation latency). The plan then starts where the commands already sent will have
      taken the bot, and is compared with the reference that much later (the reference's last
      step extrapolated for the periods past r_N). None: the model's lag_s in whole periods.
    disk_sides: sides of the polygon inscribed in the disk |u| <= f_max (a multiple of
      4: the faces normal to x and y become the cheap variable bounds).
    formulation: "condensed" (dense, controls only: fastest for short horizons) or
      "sparse" (positions kept as variables: fastest for long horizons).
    f_max_hz: the rig's frequency limit; the controller uses the smaller of this and
      the model's trained range. None: the model's range.
    amplitude: field amplitude (fraction of full scale) sent with every command.
    velocity_unit: the unit the model's velocities must be in (positions are um).
    """

    rig: str
    horizon: int = 4
    dt_s: float = 0.1
    gamma: float = 0.85
    q: np.ndarray = field(default_factory=lambda: np.eye(2))
    r: np.ndarray = field(default_factory=lambda: 0.01 * np.eye(2))
    mode: str = "gp_constant"
    sequential_iterations: int = 3
    linearisation_starts: int = 8
    dead_time_periods: int | None = None
    disk_sides: int = 16
    formulation: str = "condensed"
    f_max_hz: float | None = None
    amplitude: float = 1.0
    velocity_unit: str = "um/s"
    source: str = field(default="MpcConfig", repr=False)

    def __post_init__(self) -> None:
        src = self.source
        if not isinstance(self.rig, str) or not self.rig:
            raise ValueError(f"{src}: rig must be the rig's name (a non-empty string), got {self.rig!r}")
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or self.horizon < 1:
            raise ValueError(
                f"{src}: horizon = {self.horizon!r}; it must be an integer >= 1 (the paper uses 4)"
            )
        if not _finite_number(self.dt_s) or self.dt_s <= 0:
            raise ValueError(
                f"{src}: dt_s = {self.dt_s!r}; it must be a positive number of seconds (the paper uses 0.1)"
            )
        if not _finite_number(self.gamma) or not 0 < self.gamma <= 1:
            raise ValueError(f"{src}: gamma = {self.gamma!r}; it must be in (0, 1] (the paper uses 0.85)")
        object.__setattr__(self, "q", _weight_matrix(self.q, "q", src))
        object.__setattr__(self, "r", _weight_matrix(self.r, "r", src))
        if self.mode not in MODES:
            raise ValueError(f"{src}: mode = {self.mode!r}; choose one of {', '.join(MODES)}")
        if (
            isinstance(self.sequential_iterations, bool)
            or not isinstance(self.sequential_iterations, int)
            or self.sequential_iterations < 1
        ):
            raise ValueError(
                f"{src}: sequential_iterations = {self.sequential_iterations!r}; it must be an integer >= 1"
            )
        if (
            isinstance(self.linearisation_starts, bool)
            or not isinstance(self.linearisation_starts, int)
            or self.linearisation_starts < 0
        ):
            raise ValueError(
                f"{src}: linearisation_starts = {self.linearisation_starts!r}; it must be an integer >= 0 "
                "(0: linearise at the previous plan only)"
            )
        if self.dead_time_periods is not None and (
            isinstance(self.dead_time_periods, bool)
            or not isinstance(self.dead_time_periods, int)
            or not 0 <= self.dead_time_periods < self.horizon
        ):
            raise ValueError(
                f"{src}: dead_time_periods = {self.dead_time_periods!r}; it must be an integer in "
                f"0..horizon-1 ({self.horizon - 1}), or left out to use the model's lag"
            )
        if (
            isinstance(self.disk_sides, bool)
            or not isinstance(self.disk_sides, int)
            or self.disk_sides < 4
            or self.disk_sides % 4
        ):
            raise ValueError(
                f"{src}: disk_sides = {self.disk_sides!r}; it must be a multiple of 4 (16 keeps 98 % of f_max)"
            )
        if self.formulation not in FORMULATIONS:
            raise ValueError(
                f"{src}: formulation = {self.formulation!r}; choose one of {', '.join(FORMULATIONS)}"
            )
        if self.f_max_hz is not None and (not _finite_number(self.f_max_hz) or self.f_max_hz <= 0):
            raise ValueError(
                f"{src}: f_max_hz = {self.f_max_hz!r}; it must be a positive frequency in Hz, or left out"
            )
        if not _finite_number(self.amplitude) or not 0 < self.amplitude <= 1:
            raise ValueError(
                f"{src}: amplitude = {self.amplitude!r}; it must be in (0, 1] (fraction of full scale)"
            )
        if not isinstance(self.velocity_unit, str) or not self.velocity_unit:
            raise ValueError(f'{src}: velocity_unit = {self.velocity_unit!r}; give the unit, e.g. "um/s"')

    @classmethod
    def from_settings(cls, settings: object, *, rig: str, source: str = "rig file [control]") -> MpcConfig:
        """From the rig file's [control] section (cellbot.rig.ControlSettings): every field of this
        class the section has; the others keep their defaults."""
        names = {f.name for f in fields(cls)} - {"rig", "source"}
        values = {name: getattr(settings, name) for name in names if hasattr(settings, name)}
        return cls(rig=rig, source=source, **values)


def _finite_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
