"""The whole host over Zenoh on loopback against the simulated rig (Python firmware emulator).

frames -> vision -> estimator -> controller -> link -> firmware coil duties -> physics;
and the safe stop: killing any one node turns the field off, so does the whole host dying
(the firmware's own watchdog). Deadlines are generous (the machine is shared); the measured
figures are printed (run with -s to see them).
"""

import math
import os
import signal
import time

import numpy as np
import pytest

from cellbot.bus.messages import FirmwareStatus, RobotState, SupervisorStatus

from .conftest import STARTUP_TIMEOUT_S

ALL_NODES = ["recorder", "link", "vision", "estimator", "controller"]
# The field must be off this long after a kill: the slowest path is the firmware watchdog (500 ms);
# the rest is slack for a loaded machine. The measured figure is printed.
FIELD_OFF_DEADLINE_S = 3.0


def rolling_script(tmp_path, frequency_hz=2.0, heading_rad=0.0, duration_s=120.0):
    path = tmp_path / "script.toml"
    path.write_text(
        'format = "cellbot-command-script"\nversion = 1\n'
        f"[[step]]\nduration_s = {duration_s}\nfrequency_hz = {frequency_hz}\nheading_rad = {heading_rad}\n"
    )
    return str(path)


def measure_field_off(stack, kill) -> float:
    stack.wait(stack.field_on, STARTUP_TIMEOUT_S, "the field to come on")
    time.sleep(0.5)  # steady state
    assert stack.field_on()
    start = time.monotonic()
    kill()
    stack.wait(lambda: not stack.field_on(), FIELD_OFF_DEADLINE_S + 5, "the field to go off", poll_s=0.001)
    return time.monotonic() - start


def test_frames_to_coil_duties_move_the_cellbot(make_stack, tmp_path):
    stack = make_stack(nodes=ALL_NODES, control={"script": rolling_script(tmp_path)})
    states = stack.bus.subscribe(RobotState, newest_only=True)
    firmware = stack.bus.subscribe(FirmwareStatus, newest_only=True)
    supervisor = stack.bus.subscribe(SupervisorStatus, newest_only=True)
    stack.wait(stack.field_on, STARTUP_TIMEOUT_S, "the field to come on")
    start_um = np.array(stack.sim.position_um, dtype=float)
    stack.wait(
        lambda: np.linalg.norm(np.array(stack.sim.position_um) - start_um) > 10.0,
        30,
        "the cellbot to roll 10 um",
    )
    # the estimator follows the true position (through camera, vision and calibration); the field comes
    # on from the script before vision and the estimator need be up, so they get the startup's deadline
    state = stack.wait(
        lambda: (s := states.get(0.1)) and s.valid and s, STARTUP_TIMEOUT_S, "a valid RobotState"
    )
    true_um = np.array(stack.sim.position_um, dtype=float)
    assert np.linalg.norm([state.x_um - true_um[0], state.y_um - true_um[1]]) < 10.0
    fw = stack.wait(lambda: firmware.get(0.1), STARTUP_TIMEOUT_S, "FirmwareStatus")
    assert fw.link == "connected" and fw.state == "ACTIVE" and fw.frequency_hz == pytest.approx(2.0)
    sup = stack.wait(lambda: supervisor.get(0.1), STARTUP_TIMEOUT_S, "SupervisorStatus")
    assert not sup.safe and set(sup.nodes.values()) == {"alive"}
    assert np.any(stack.driver._duty != 0.0)


@pytest.mark.parametrize("node", ["controller", "vision", "estimator", "recorder", "link"])
def test_killing_any_node_turns_the_field_off(make_stack, tmp_path, node):
    stack = make_stack(nodes=ALL_NODES, control={"script": rolling_script(tmp_path)})
    elapsed_s = measure_field_off(stack, lambda: os.kill(stack.node_pid(node), signal.SIGKILL))
    print(f"\nfield off {1000 * elapsed_s:.0f} ms after SIGKILL of {node}")
    assert elapsed_s < FIELD_OFF_DEADLINE_S
    if node != "link":  # the link sent STOP (IDLE); a dead link leaves it to the watchdog (FAULT)
        assert stack.driver.state.name == "IDLE"
        assert stack.driver.watchdog_trips == 0


def test_the_firmware_watchdog_turns_the_field_off_when_the_whole_host_dies(make_stack, tmp_path):
    stack = make_stack(
        nodes=["link", "controller"], control={"script": rolling_script(tmp_path)}, extra={"safety": {}}
    )
    elapsed_s = measure_field_off(stack, lambda: os.killpg(stack.up.pid, signal.SIGKILL))
    print(f"\nfield off {1000 * elapsed_s:.0f} ms after SIGKILL of the whole host (firmware watchdog 500 ms)")
    assert stack.driver.state.name == "FAULT" and stack.driver.fault.name == "WATCHDOG"
    assert elapsed_s < FIELD_OFF_DEADLINE_S
    assert math.isclose(stack.driver.config.watchdog_timeout_ms, 500)
