"""What keeps a node's deadlines on a busy machine: OS priority, its own timer thread, missed deadlines counted.

The supervisor routes every message (it is the bus router), so `cellbot up` asks the
same for its own process; a child it starts without asking drops what it inherited
(cellbot.supervised_process). A node the supervisor marks real-time (rig file `[supervisor] realtime`) finds the
wanted priority in CELLBOT_REALTIME and asks the OS for it before its bus session
starts any thread, so every thread it starts inherits it: SCHED_FIFO first, then a
lower nice value, else it runs as it is. What it got is said in words (`granted`),
carried in its heartbeat, and shown by `cellbot status` and the dashboard. A lab PC
without the right (no root, no CAP_SYS_NICE, no rtprio limit) runs on, saying so.

`DeadlineTimer` runs one plain method of a node on a thread of its own, every
period and at once when kicked (new input), so bus callbacks, heartbeats and
logging on the node's main thread never delay it. Its period runs on the node's
clock (cellbot.bus.clock): wall time, or the simulator's. `DeadlineCounter` counts the
deadlines a node misses, so a late heartbeat shows up as a number rather than as
a watchdog trip.
"""

from __future__ import annotations

import functools
import logging
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass

from ..bus.clock import WallClock
from ..supervised_process import PRIORITY_ENV

log = logging.getLogger("cellbot.realtime")

FALLBACK_NICE = -10  # asked for when SCHED_FIFO is refused


def _threads() -> list[int]:
    """This process's threads (Linux schedules each on its own), or [0] (the caller) elsewhere."""
    try:
        return [int(tid) for tid in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def request_priority(fifo_priority: int) -> str:
    """Ask for SCHED_FIFO at `fifo_priority` for every thread of this process, else nice FALLBACK_NICE;
    returns what was granted, in words ("SCHED_FIFO 20", "nice -10 (SCHED_FIFO refused: ...)", "normal (...)")."""
    refused = ""
    if hasattr(os, "sched_setscheduler"):
        try:
            for tid in _threads():
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(fifo_priority))
            return f"SCHED_FIFO {fifo_priority}"
        except (OSError, ValueError) as exc:
            refused = f"SCHED_FIFO refused: {exc.strerror if isinstance(exc, OSError) else exc}"
    else:
        refused = "no SCHED_FIFO on this system"
    try:
        for tid in _threads():
            os.setpriority(os.PRIO_PROCESS, tid, FALLBACK_NICE)
        return f"nice {FALLBACK_NICE} ({refused})"
    except (OSError, AttributeError) as exc:
        return f"normal ({refused}; nice {FALLBACK_NICE} refused: {getattr(exc, 'strerror', exc)})"


def priority_from_environment() -> str:
    """Apply the priority the supervisor asked for in PRIORITY_ENV; "" when none was asked."""
    wanted = os.environ.get(PRIORITY_ENV, "")
    if not wanted:
        return ""
    if not wanted.isdigit() or not 1 <= int(wanted) <= 99:
        return f"normal ({PRIORITY_ENV}={wanted!r} is not a priority 1..99)"
    granted = request_priority(int(wanted))
    log.info("priority: %s", granted)
    return granted


@dataclass
class DeadlineCounter:
    """Deadlines met and missed: `check(due_s, done_s)` counts a miss when done more than
    `tolerance_s` after due; `worst_late_s` is the latest so far."""

    tolerance_s: float
    misses: int = 0
    checked: int = 0
    worst_late_s: float = 0.0

    def check(self, due_s: float, done_s: float) -> bool:
        late_s = done_s - due_s
        self.checked += 1
        self.worst_late_s = max(self.worst_late_s, late_s)
        missed = late_s > self.tolerance_s
        self.misses += missed
        return missed


class DeadlineTimer:
    """Calls `work(now_s)` on its own thread every `period_s`, and at once after `kick()`.

    On a clock that follows the simulator and with `next_due` given, it runs instead on every new
    simulated time and at the time `next_due()` names after each run: what a poll every period would
    look for can only have come with a step, so the simulator steps on as far as the work allows.
    Exceptions from `work` end the timer and are re-raised by `stop()`, so a node's failure
    is not silent."""

    def __init__(
        self,
        name: str,
        period_s: float,
        work: Callable[[float], None],
        clock: WallClock | None = None,
        *,
        next_due: Callable[[], float] | None = None,
    ):
        self.period_s = period_s
        self._work = work
        self._clock = clock or WallClock()
        self._next_due = next_due if self._clock.follows_simulator else None
        self._kicked = threading.Event()
        self._stopping = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=f"{name}-timer", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def kick(self) -> None:
        self._kicked.set()
        self._clock.wake()

    @property
    def failed(self) -> bool:
        return self._error is not None

    def stop(self) -> None:
        self._stopping.set()
        self.kick()
        if self._thread.is_alive():
            self._thread.join()
        if self._error is not None:
            raise self._error

    def _stepped_or_kicked(self, ran_ns: int) -> bool:
        return self._kicked.is_set() or self._clock.now_ns() != ran_ns

    def _run(self) -> None:
        # whole ns: on the simulated clock a float sum of periods can fall a rounding short of the
        # step it means, and the period would never count as due
        period_ns = round(self.period_s * 1e9)
        next_ns = ran_ns = self._clock.now_ns()
        try:
            while not self._stopping.is_set():
                timeout_s = max(0, next_ns - self._clock.now_ns()) * 1e-9
                if self._clock.released:  # the process stops: periods on the wall until stop(), no spin
                    self._kicked.wait(max(timeout_s, 1e-3))
                elif self._next_due is not None:
                    self._clock.wait_for(functools.partial(self._stepped_or_kicked, ran_ns), timeout_s)
                else:
                    self._clock.wait_for(self._kicked.is_set, timeout_s)
                self._kicked.clear()
                if self._stopping.is_set():
                    return
                now_ns = ran_ns = self._clock.now_ns()
                self._work(now_ns * 1e-9)
                if self._next_due is not None:  # when it names (to the ns), else the next step
                    next_ns = max(round(self._next_due() * 1e9), now_ns + 1)
                # a period's run (not a kick): the next one a period on, or from now if late
                elif now_ns >= next_ns:
                    next_ns = next_ns + period_ns if now_ns - next_ns < period_ns else now_ns + period_ns
        except BaseException as exc:  # handed to stop(): the node's thread raises it
            self._error = exc
