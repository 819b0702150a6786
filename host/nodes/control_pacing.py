"""When the controller's next period starts: on the state that arrives, not on a clock tick.

A period of `period_s` starts with a new RobotState, so a frame's command leaves as
soon as its state exists. How the window for that state opens depends on how states
come (counted over the last period):
- one per period or fewer (a camera at the control rate or slower): the camera sets
  the pace. The window opens `(1 - early_fraction)` periods after the last start,
  and the next period is due one period after this one started. A steady camera's
  state therefore never waits for a tick, whatever its phase.
- several per period (a camera faster than the control rate): the nominal grid sets
  the pace (one period on from the last nominal start), and the first state within
  `early_fraction` of a period before it starts the period. So the mean period stays
  `period_s`, which the dead-time compensation and the workflow jobs count on. A state
  that came before the window opened is then passed over for the next one (`fresh_only`):
  it would have waited, and a newer one is at most a frame away.
Without a state the period starts on the clock at the deadline, `late_fraction` of a
period after it was due. Pure: times in, times out; the node feeds it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class ControlPacing:
    period_s: float
    early_fraction: float = 0.2
    late_fraction: float = 0.5

    def __post_init__(self) -> None:
        self.due_s: float | None = None  # the nominal start of the next period (None before the first)
        self._last_start_s = -math.inf
        self._states = 0  # states seen since the last start
        self._dense = False  # several states per period in the last one

    def state_arrived(self) -> None:
        self._states += 1

    @property
    def fresh_only(self) -> bool:
        """Only a state that arrives after the window opened starts the period (else the held one at the deadline)."""
        return self._dense

    def opens_s(self) -> float:
        """From this time a new state starts the period."""
        if self.due_s is None:
            return -math.inf
        if self._dense:
            return self.due_s - self.early_fraction * self.period_s
        return self._last_start_s + (1.0 - self.early_fraction) * self.period_s

    def deadline_s(self) -> float:
        """The latest start: without a state by then, the period starts on the clock."""
        if self.due_s is None:
            return -math.inf
        return self.due_s + self.late_fraction * self.period_s

    def started(self, now_s: float, by_state: bool) -> None:
        """A period started now, with a new state or on the clock at the deadline."""
        self._dense = self._states >= 2
        if self.due_s is None or (by_state and not self._dense):
            self.due_s = now_s + self.period_s
        else:
            self.due_s = max(self.due_s + self.period_s, now_s)
        self._last_start_s, self._states = now_s, 0
