"""Faults on the whole stack (`cellbot up` with real node processes over Zenoh, the simulated rig in
this process, as in tests/integration): camera frames stop, the cellbot leaves the picture, the bus
is partitioned (the router frozen). Each measures how long the field stays on after the fault
(printed; run with -s) against a generous bound; the deadline analysis is in docs/safety.md.
One stack serves the module: each test restores a healthy rig before it ends.
"""

import os
import signal
import time

import numpy as np
import pytest

from tests.integration.conftest import STARTUP_TIMEOUT_S, Stack

pytestmark = pytest.mark.realtime  # on the wall clock: `make test-load` runs it under load

NODES = ["link", "vision", "estimator", "controller"]
BOUND_S = 3.0  # far above the stated deadlines (about 0.5 s): the machine is shared


class FaultyCamera(Stack):
    """The stack with a camera that can go dark (no frames) or show an empty field of view."""

    mode = "normal"  # normal | none | empty

    def _publish_frame(self, pixels, t_ns):
        if self.mode == "none":
            return
        super()._publish_frame(np.full_like(pixels, 200) if self.mode == "empty" else pixels, t_ns)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("faults")
    script = tmp_path / "script.toml"
    script.write_text(
        'format = "cellbot-command-script"\nversion = 1\n'
        "[[step]]\nduration_s = 600.0\nfrequency_hz = 2.0\nheading_rad = 0.0\n"
    )
    s = FaultyCamera(
        tmp_path,
        nodes=NODES,
        control={"script": str(script)},
        extra={"safety": {"vision_lost_frames": 5, "detection_timeout_ms": 500}},
    )
    try:
        yield s.start()
    finally:
        s.close()


def field_on_after(stack, fault) -> float:
    """Seconds from `fault()` until the coils are off."""
    stack.wait(stack.field_on, STARTUP_TIMEOUT_S, "the field to come on")
    time.sleep(0.5)
    assert stack.field_on()
    start = time.monotonic()
    fault()
    stack.wait(lambda: not stack.field_on(), BOUND_S + 5, "the field to go off", poll_s=0.001)
    return time.monotonic() - start


def test_camera_frames_stopping_turns_the_field_off(stack):
    elapsed_s = field_on_after(stack, lambda: setattr(stack, "mode", "none"))
    print(f"\nfield off {1000 * elapsed_s:.0f} ms after the camera's last frame (detection_timeout_ms 500)")
    stack.mode = "normal"
    assert elapsed_s < BOUND_S and stack.driver.state.name == "IDLE"  # the link's STOP, not the watchdog
    stack.wait(stack.field_on, 30, "the field back on when frames return")


def test_the_cellbot_lost_for_n_frames_turns_the_field_off(stack):
    elapsed_s = field_on_after(stack, lambda: setattr(stack, "mode", "empty"))
    print(f"\nfield off {1000 * elapsed_s:.0f} ms after the cellbot left the picture (5 frames at 10 fps)")
    stack.mode = "normal"
    assert elapsed_s < BOUND_S and stack.driver.state.name == "IDLE"
    stack.wait(stack.field_on, 30, "the field back on when vision finds the cellbot again")


def test_a_partitioned_bus_turns_the_field_off(stack):
    """SIGSTOP of the router (the supervisor): no node hears another; the link stops the field on
    its own (stale commands, silent supervisor) and the firmware watchdog backs it up."""
    pid = stack.up.pid
    try:
        elapsed_s = field_on_after(stack, lambda: os.kill(pid, signal.SIGSTOP))
    finally:
        os.kill(pid, signal.SIGCONT)
    print(f"\nfield off {1000 * elapsed_s:.0f} ms after the bus was partitioned (command_stale_ms 300)")
    assert elapsed_s < BOUND_S
