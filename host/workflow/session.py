"""What a workflow step needs of a rig: observe, apply a command, let a period pass."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..control.command import FieldCommand


@dataclass(frozen=True)
class Observation:
    """What the host knows at the start of a control period (stage um, s).

    `true_position_um` is the ground truth a simulator knows (NaN at a real rig).
    """

    t_s: float
    position_um: np.ndarray
    velocity_um_s: np.ndarray
    valid: bool
    found: bool
    true_position_um: np.ndarray
    driver_state: str


class RigSession(Protocol):
    dt_s: float

    @property
    def time_s(self) -> float: ...

    def observe(self) -> Observation:
        """The newest observation (at the start of the coming period)."""

    def apply(self, command: FieldCommand) -> None:
        """The command for the coming period (field off is sent as STOP)."""

    def tick(self) -> Observation:
        """Let one control period pass; the observation at its end."""

    def close(self) -> None:
        """Field off and release the rig."""
