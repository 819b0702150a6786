"""A process that `cellbot up` started follows its supervisor, so closing the terminal or killing
the supervisor never leaves a node (or the simulator) driving the rig alone.

The supervisor names itself in CELLBOT_SUPERVISOR_PID; on Linux the child asks the kernel for SIGTERM
when its parent dies (PR_SET_PDEATHSIG). Kept apart from the node base class so that the simulator
(`cellbot sim`) follows the supervisor without importing the bus.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

SUPERVISOR_PID_ENV = "CELLBOT_SUPERVISOR_PID"
PR_SET_PDEATHSIG = 1  # linux/prctl.h


def follow_supervisor() -> int | None:
    """The supervisor's pid when this process is its child; asks the kernel for SIGTERM on its death
    (Linux). A supervisor already gone by now raises SIGTERM at once."""
    pid = os.environ.get(SUPERVISOR_PID_ENV, "")
    if not pid.isdigit():
        return None
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != int(pid):
        os.kill(os.getpid(), signal.SIGTERM)
    return int(pid)
