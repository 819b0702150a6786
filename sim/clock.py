"""One clock interface for simulated and real time.

Code that waits or timestamps takes a `Clock`, so the same loop runs paced by the
wall clock (multi-process stack, `cellbot sim`) or in lockstep with simulated
time (experiments and tests, as fast as the CPU allows). Time is integer
nanoseconds; seconds are a convenience view of the same value.
"""

from __future__ import annotations

import time


class Clock:
    """Base: `now_ns` and `sleep_until_ns` are what an implementation provides."""

    def now_ns(self) -> int:
        raise NotImplementedError

    def sleep_until_ns(self, t_ns: int) -> None:
        raise NotImplementedError

    def now_s(self) -> float:
        return self.now_ns() * 1e-9

    def sleep_until(self, t_s: float) -> None:
        self.sleep_until_ns(round(t_s * 1e9))

    def sleep(self, dt_s: float) -> None:
        self.sleep_until_ns(self.now_ns() + round(dt_s * 1e9))


class RealTimeClock(Clock):
    """Wall-clock time from time.monotonic_ns; sleeping really sleeps."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until_ns(self, t_ns: int) -> None:
        delay_ns = t_ns - time.monotonic_ns()
        if delay_ns > 0:
            time.sleep(delay_ns * 1e-9)


class LockstepClock(Clock):
    """Simulated time that moves only when someone sleeps or advances it.

    Sleeping until a time in the future jumps there at once; sleeping until the
    past does nothing (time never runs backwards).
    """

    def __init__(self, start_ns: int = 0):
        if start_ns < 0:
            raise ValueError(f"start_ns is {start_ns}; simulated time starts at 0 or later")
        self._now_ns = int(start_ns)

    def now_ns(self) -> int:
        return self._now_ns

    def sleep_until_ns(self, t_ns: int) -> None:
        self._now_ns = max(self._now_ns, int(t_ns))

    def advance(self, dt_s: float) -> None:
        """Move simulated time forward by dt_s (>= 0)."""
        if not dt_s >= 0:
            raise ValueError(f"dt_s is {dt_s}; lockstep time only moves forward (dt_s >= 0)")
        self.sleep(dt_s)
