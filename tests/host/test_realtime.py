"""Real-time help for the nodes: priority with a graceful fallback, deadlines counted, the timer thread."""

import subprocess
import sys
import threading
import time

import pytest

from cellbot.bus.messages import NodeHeartbeat
from cellbot.nodes import realtime
from cellbot.nodes.realtime import DeadlineCounter, DeadlineTimer, priority_from_environment, request_priority
from cellbot.rig import load_rig
from cellbot.run_cli import status_report
from cellbot.supervised_process import CLOCK_ENV
from cellbot.supervisor import node_env


def test_a_deadline_counts_as_missed_only_beyond_its_tolerance():
    counter = DeadlineCounter(tolerance_s=0.010)
    assert not counter.check(due_s=1.0, done_s=1.009)
    assert counter.check(due_s=2.0, done_s=2.011)
    assert (counter.misses, counter.checked) == (1, 2)
    assert counter.worst_late_s == pytest.approx(0.011)


def test_priority_is_granted_to_every_thread_of_a_fresh_process():
    """In a child, so this test process keeps its own scheduling."""
    code = (
        "import os, threading\n"
        "from cellbot.nodes.realtime import request_priority\n"
        "print(request_priority(5))\n"
        "policy = lambda: os.sched_getscheduler(0)\n"
        "t = threading.Thread(target=lambda: print(policy() == os.SCHED_FIFO))\n"
        "t.start(); t.join()\n"
        "pid = os.fork()\n"
        "if pid == 0:\n"
        "    from cellbot.supervised_process import drop_priority\n"
        "    drop_priority()\n"
        "    os._exit(policy())\n"
        "print(os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]) == os.SCHED_OTHER)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    granted, thread_inherits, child_resets = out.split("\n")[:3]
    assert granted.startswith(("SCHED_FIFO 5", "nice -10", "normal ("))
    if granted.startswith("SCHED_FIFO"):
        assert thread_inherits == "True"  # a thread started afterwards inherits it
        assert child_resets == "True"  # a child not asked to keep it drops it (the supervisor's others)


def test_without_the_right_it_falls_back_to_nice_then_runs_as_it_is(monkeypatch):
    def refuse(*_):
        raise PermissionError(1, "Operation not permitted")

    niced = []
    monkeypatch.setattr(realtime.os, "sched_setscheduler", refuse)
    monkeypatch.setattr(realtime.os, "setpriority", lambda *args: niced.append(args))
    granted = request_priority(20)
    assert granted == "nice -10 (SCHED_FIFO refused: Operation not permitted)"
    assert niced and all(args[2] == -10 for args in niced)
    monkeypatch.setattr(realtime.os, "setpriority", refuse)
    assert request_priority(20) == (
        "normal (SCHED_FIFO refused: Operation not permitted; nice -10 refused: Operation not permitted)"
    )


def test_the_environment_names_the_priority_and_a_bad_one_is_said(monkeypatch):
    monkeypatch.delenv(realtime.PRIORITY_ENV, raising=False)
    assert priority_from_environment() == ""
    monkeypatch.setenv(realtime.PRIORITY_ENV, "200")
    assert "is not a priority 1..99" in priority_from_environment()


def test_the_supervisor_asks_for_priority_for_the_realtime_nodes_only(tmp_path):
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text('name = "rt"\n[supervisor]\nrealtime = ["link", "camera"]\nrealtime_priority = 30\n')
    rig = load_rig(rig_file)
    assert node_env(rig, "link", {"A": "1"}) == {"A": "1", realtime.PRIORITY_ENV: "30"}
    assert node_env(rig, "camera", {"A": "1"}) == {"A": "1", realtime.PRIORITY_ENV: "29"}  # less urgent
    assert node_env(rig, "vision", {"A": "1"}) == {"A": "1"}


def test_on_the_simulated_clock_nodes_follow_it_and_none_asks_for_real_time_priority(tmp_path):
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text('name = "rt"\nsimulated = true\n[supervisor]\nclock = "simulated"\n')
    rig = load_rig(rig_file)
    assert not rig.supervisor.asks_realtime
    assert node_env(rig, "link", {"A": "1"}) == {"A": "1", CLOCK_ENV: "simulated"}
    assert node_env(rig, "recorder", {"A": "1"}) == {"A": "1"}  # an observer stays on wall time


def test_the_timer_runs_at_once_when_kicked_and_hands_its_failure_to_stop():
    ran = threading.Event()
    timer = DeadlineTimer("test", period_s=3600.0, work=lambda now: ran.set())
    timer.start()
    assert ran.wait(10)  # the first period starts at once
    ran.clear()
    timer.kick()
    assert ran.wait(10)  # long before the hour
    timer.stop()

    failing = threading.Event()

    def fail(now):
        failing.set()
        raise RuntimeError("port gone")

    broken = DeadlineTimer("test", period_s=0.001, work=fail)
    broken.start()
    assert failing.wait(10)
    with pytest.raises(RuntimeError, match="port gone"):
        broken.stop()
    assert broken.failed


def test_the_timer_keeps_its_period_once_the_clock_is_released_instead_of_spinning():
    """SIGTERM releases the node's clock (no wait blocks, so every thread reaches its teardown). The
    link's timer must not spin then: calling its work in a tight loop starved the link's own teardown
    (its STOP came after the driver's watchdog, test_up_lifecycle's SIGKILL case, 1 run in 2)."""
    from cellbot.bus.clock import WallClock

    clock, runs = WallClock(), []
    timer = DeadlineTimer("test", period_s=3600.0, work=runs.append, clock=clock)
    timer.start()
    for _ in range(1000):  # its first period runs at once
        if runs:
            break
        time.sleep(0.01)
    clock.release()
    time.sleep(0.3)  # a spinning timer runs its work thousands of times here
    assert len(runs) <= 2, len(runs)
    timer.stop()  # and it still stops at once


def test_status_says_what_priority_each_node_got_and_its_missed_deadlines(tmp_path):
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text('name = "rt"\n')
    beats = {"link": NodeHeartbeat(node="link", loop_hz=10.0, priority="SCHED_FIFO 20", deadline_misses=3)}
    text = status_report(load_rig(rig_file), None, None, beats, {"link": True})
    assert "[priority SCHED_FIFO 20, 3 deadline misses]" in text
