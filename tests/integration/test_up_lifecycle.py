"""`cellbot up` takes its nodes with it: SIGKILL or SIGHUP of the supervisor leaves nothing running
(and the link sends STOP on its way out); a second `cellbot up` on the same rig is refused with
the PIDs in its way; Ctrl-C during start-up leaves nothing behind; `cellbot status` with no stack
says so in one line. The field-off time after SIGKILL of the supervisor is printed (run with -s).
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cellbot.port_holders import rig_holders
from cellbot.rig import load_rig

from .conftest import STARTUP_TIMEOUT_S, child_pids, free_port, toml_text, wait_for
from .test_stack import FIELD_OFF_DEADLINE_S, measure_field_off, rolling_script

pytestmark = pytest.mark.slow
NODES = ["link", "controller"]
# the emulated board answers from the test process: tolerate its late replies on a loaded machine
TOLERANT = {"serial": {"reply_timeout_ms": 250}}


def running(pid: int) -> bool:
    """True while `pid` exists and is not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def wait_gone(pids, what: str) -> None:
    wait_for(lambda: not any(running(pid) for pid in pids), 20, what)


def test_sigkill_of_the_supervisor_stops_every_node_and_the_link_sends_stop(make_stack, tmp_path):
    stack = make_stack(nodes=NODES, control={"script": rolling_script(tmp_path)}, extra=TOLERANT)
    stack.wait(stack.field_on, STARTUP_TIMEOUT_S, "the field to come on")
    children = list(child_pids(stack.up.pid))
    assert len(children) == len(NODES)
    elapsed_s = measure_field_off(stack, lambda: os.kill(stack.up.pid, signal.SIGKILL))
    print(f"\nfield off {1000 * elapsed_s:.0f} ms after SIGKILL of the supervisor alone (nodes follow it)")
    assert elapsed_s < FIELD_OFF_DEADLINE_S
    # the link's STOP, not the driver's watchdog: a node's stop survives the burst of SIGTERMs (one for
    # each thread of the supervisor), and the nodes exit at normal priority, so the emulated driver runs
    assert stack.driver.state.name == "IDLE", f"{stack.driver.state.name} {stack.driver.fault.name}"
    assert stack.driver.watchdog_trips == 0
    wait_gone(children, "every node to end with its supervisor")


def test_a_second_up_is_refused_with_the_pids_and_sighup_ends_the_stack(make_stack, tmp_path):
    stack = make_stack(nodes=NODES, control={"script": rolling_script(tmp_path)}, extra=TOLERANT)
    stack.wait(stack.field_on, STARTUP_TIMEOUT_S, "the field to come on")
    children = list(child_pids(stack.up.pid))
    second = subprocess.run(
        [sys.executable, "-m", "cellbot.cli", "up", "--rig", str(stack.rig_file)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert second.returncode == 2 and second.stdout == "", second.stderr
    [line] = second.stderr.splitlines()
    assert line.startswith("cellbot up: error: another stack holds this rig:")
    assert f"pid {stack.up.pid} (cellbot up --rig {stack.rig_file}) listens on the bus endpoint" in line
    assert all(f"pid {pid} " in line for pid in children)
    assert stack.field_on()  # the running stack is untouched

    os.kill(stack.up.pid, signal.SIGHUP)  # the terminal closed
    assert stack.up.wait(30) == 0
    wait_gone(children, "every node to end with its supervisor")
    assert stack.driver.state.name == "IDLE"


def test_ctrl_c_during_start_up_leaves_nothing_running(tmp_path):
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(
        toml_text(
            {
                "name": f"int{os.getpid()}",
                "simulated": True,
                "bus": {"router": f"tcp/127.0.0.1:{free_port()}"},
            }
        )
    )
    up = subprocess.Popen(
        [sys.executable, "-m", "cellbot.cli", "up", "--rig", str(rig_file)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        wait_for(
            lambda: any(" sim " in cmd for cmd in child_pids(up.pid).values()),
            STARTUP_TIMEOUT_S,
            "the simulator to start",
        )
        time.sleep(0.5)  # inside the simulator's start-up
        children = list(child_pids(up.pid))
        os.killpg(up.pid, signal.SIGINT)  # Ctrl-C in the terminal: the whole foreground group
        out, _ = up.communicate(timeout=60)
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)
    assert up.returncode == 0 and "Traceback" not in out and "interrupted" not in out, out
    wait_gone(children, "the simulator and nodes to end")
    assert rig_holders(load_rig(rig_file), str(rig_file)) == []


def test_status_without_a_stack_says_so_in_one_line(tmp_path):
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(toml_text({"name": "nostack", "bus": {"router": f"tcp/127.0.0.1:{free_port()}"}}))
    result = subprocess.run(
        [sys.executable, "-m", "cellbot.cli", "status", "--rig", str(rig_file)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and result.stdout == ""
    [line] = result.stderr.splitlines()
    assert line.startswith("cellbot status: error: no bus router at tcp/127.0.0.1:") and "cellbot up" in line
