"""Ctrl-C at a control period's boundary, so an interrupted in-process run never leaves a half-stepped rig.

A KeyboardInterrupt raised in the middle of a lockstep period (halfway through the simulator's step,
the link's write or the estimator's update) leaves state that the field-off and the run log's last
save then trip over. While a `HeldInterrupts` is installed in the main thread, the first Ctrl-C is
held until the next period boundary, where `check()` raises it; a second one interrupts at once.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any


class HeldInterrupts:
    """SIGINT held to period boundaries from `install()` to `restore()`; a no-op where Python does not
    own SIGINT's default handler (a worker thread, an ignored or re-assigned signal)."""

    def __init__(self) -> None:
        self.pending = 0
        self._previous: Callable[[int, FrameType | None], Any] | int | None = None

    def install(self) -> HeldInterrupts:
        if (
            threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGINT) is signal.default_int_handler
        ):
            self._previous = signal.signal(signal.SIGINT, self._hold)
        return self

    def check(self) -> None:
        """At a period boundary: raise the Ctrl-C held since the last one."""
        if self.pending:
            self.pending = 0
            raise KeyboardInterrupt

    def restore(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None

    def _hold(self, signum, frame) -> None:
        self.pending += 1
        if self.pending > 1:  # asked twice: at once, wherever the run is
            self.pending = 0
            raise KeyboardInterrupt
