"""A process that `cellbot up` started follows its supervisor, so closing the terminal or killing
the supervisor never leaves a node (or the simulator) driving the rig alone.

The supervisor names itself in CELLBOT_SUPERVISOR_PID; on Linux the child asks the kernel for SIGTERM
when its parent dies (PR_SET_PDEATHSIG). Kept apart from the node base class so that the simulator
(`cellbot sim`) follows the supervisor without importing the bus. A child the supervisor gave no
real-time priority leaves the one it inherited from a real-time supervisor here; a real-time node
leaves its own once its outputs are safe (cellbot.nodes.base.run_node).
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

SUPERVISOR_PID_ENV = "CELLBOT_SUPERVISOR_PID"
PRIORITY_ENV = "CELLBOT_REALTIME"  # the SCHED_FIFO priority (1..99) the supervisor asks of a node
# "simulated": the node follows the simulator's clock on the bus (cellbot.bus.clock)
CLOCK_ENV = "CELLBOT_CLOCK"
PR_SET_PDEATHSIG = 1  # linux/prctl.h


def follow_supervisor() -> int | None:
    """The supervisor's pid when this process is its child; asks the kernel for SIGTERM on its death
    (Linux). A supervisor already gone by now raises SIGTERM at once."""
    pid = os.environ.get(SUPERVISOR_PID_ENV, "")
    if not pid.isdigit():
        return None
    end_with_parent(int(pid))
    if not os.environ.get(PRIORITY_ENV):
        drop_priority()
    return int(pid)


def end_with_parent(parent_pid: int) -> None:
    """SIGTERM for this process when its parent dies (Linux: the kernel sends it); at once when
    `parent_pid` is no longer its parent. Also a campaign's worker processes: a campaign killed
    never leaves them running their scenarios for minutes."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent_pid:
        os.kill(os.getpid(), signal.SIGTERM)


def drop_priority() -> None:
    """Back to normal scheduling, every thread: a real-time supervisor's child inherits its priority
    (its threads must, so SCHED_RESET_ON_FORK is no option), and only the nodes it names keep one,
    until they stop."""
    if not hasattr(os, "sched_getscheduler"):
        return
    try:
        threads = [int(tid) for tid in os.listdir("/proc/self/task")]
    except OSError:
        threads = [0]
    for tid in threads:
        if os.sched_getscheduler(tid) not in (os.SCHED_OTHER, getattr(os, "SCHED_BATCH", -1)):
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        if os.getpriority(os.PRIO_PROCESS, tid) < 0:
            os.setpriority(os.PRIO_PROCESS, tid, 0)  # raising one's nice value needs no right
