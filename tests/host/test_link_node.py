"""The link node in this process against the firmware emulator served on a real pty.

Conditions are polled with generous deadlines; nothing asserts on timing.
"""

import math
import os
import socket
import threading
import time

import pytest

from cellbot import protocol as p
from cellbot.bus.messages import FieldRequest, FirmwareStatus, SupervisorStatus
from cellbot.bus.zenoh_bus import Bus
from cellbot.control.command import FieldCommand
from cellbot.nodes.link import LinkNode
from cellbot.rig import load_rig
from cellbot.sim.emulator import FirmwareEmulator
from cellbot.sim.pty_port import PtyPort
from cellbot.sim.scenario import load_default
from cellbot.workflow.lockstep import LockstepRig

pytestmark = pytest.mark.realtime  # on the wall clock: `make test-load` runs it under load


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(condition, timeout_s=20.0, what="condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.005)
    raise AssertionError(f"timed out waiting for {what}")


def never(condition, seconds):
    """Polls `condition` for `seconds`; False if it never held."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if condition():
            return False
        time.sleep(0.001)
    return True


class Board:
    """The emulator on a pty, paced by the wall clock; `port_link` is a symlink the link opens."""

    def __init__(self, tmp_path):
        self.port_link = tmp_path / "ttyCELLBOT"
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self._plug(FirmwareEmulator())
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _plug(self, driver):
        self.pty, self.driver, self.t0 = PtyPort(), driver, time.monotonic()
        if self.port_link.is_symlink():
            self.port_link.unlink()
        self.port_link.symlink_to(self.pty.path)

    def replug(self, driver=None):
        """The USB cable out and in: the old port vanishes, a new one appears at the same name."""
        with self.lock:
            self.pty.close()
            self._plug(driver or FirmwareEmulator())

    def reset(self):
        """The board reboots on the same port: a fresh firmware, uptime from 0."""
        with self.lock:
            self.driver, self.t0 = FirmwareEmulator(), time.monotonic()

    def _serve(self):
        while not self.stop.is_set():
            with self.lock:
                try:
                    data = self.pty.receive(0.001)
                except OSError:
                    data = b""
                self.driver.advance_to(max(self.driver.time_s, time.monotonic() - self.t0))
                if data:
                    self.driver.write(data)
                out = self.driver.read()
                if out:
                    self.pty.send(out)
            time.sleep(0.0005)

    def close(self):
        self.stop.set()
        self.thread.join(5)
        self.pty.close()


@pytest.fixture
def rig_and_bus(tmp_path):
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(
        f'name = "link{os.getpid()}"\n[bus]\nrouter = "tcp/127.0.0.1:{free_port()}"\n'
        f'[serial]\nport = "{tmp_path / "ttyCELLBOT"}"\n[safety]\ncommand_stale_ms = 300\n'
    )
    rig = load_rig(rig_file)
    with Bus(rig.bus, "test", as_router=True) as bus:
        yield rig, bus


@pytest.fixture
def stack(tmp_path, rig_and_bus):
    rig, bus = rig_and_bus
    board = Board(tmp_path)
    node = LinkNode(rig, bus)
    statuses = bus.subscribe(FirmwareStatus, newest_only=True)
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    commands = bus.publisher(FieldRequest)
    supervisor = bus.publisher(SupervisorStatus)
    try:
        wait_for(lambda: node.session.connected, what="the handshake")
        yield board, node, commands, supervisor, statuses
    finally:
        node.stopping.set()
        thread.join(10)
        board.close()


def roll(commands, f=2.0, heading=0.3, amplitude=0.8, **extra):
    commands.put(
        FieldRequest(frequency_hz=f, heading_rad=heading, amplitude=amplitude, source="controller", **extra)
    )


def keep_rolling(commands, board, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        roll(commands)
        time.sleep(0.05)


def test_a_command_reaches_the_coils_and_status_is_published(stack):
    board, node, commands, _, statuses = stack
    roll(commands)
    wait_for(lambda: board.driver.state == p.State.ACTIVE, what="the field on")
    assert board.driver._frequency_hz == pytest.approx(2.0)
    wait_for(
        lambda: (s := statuses.get(0.1)) is not None and s.state == "ACTIVE", what="FirmwareStatus ACTIVE"
    )


def test_a_stale_command_stops_the_field(stack):
    board, node, commands, _, _ = stack
    roll(commands)
    wait_for(lambda: board.driver.state == p.State.ACTIVE, what="the field on")
    wait_for(lambda: board.driver.state == p.State.IDLE, what="STOP after the command went stale")
    assert board.driver.watchdog_trips == 0  # the link stopped it, not the firmware's watchdog


@pytest.mark.parametrize("bad", [{"f": math.nan}, {"heading": math.inf}, {"amplitude": 1.5}, {"f": 50.0}])
def test_a_bad_command_is_refused_and_stops_the_field(stack, bad):
    board, node, commands, _, statuses = stack
    roll(commands)
    wait_for(lambda: board.driver.state == p.State.ACTIVE, what="the field on")
    roll(commands, **bad)
    wait_for(lambda: board.driver.state == p.State.IDLE, timeout_s=5, what="STOP instead of the bad command")
    assert node.gate.refused == 1 and board.driver.rejected == 0  # refused at the link, never sent
    wait_for(
        lambda: (s := statuses.get(0.1)) is not None and s.counters["link"]["refused_commands"] == 1,
        what="the refusal counted in FirmwareStatus",
    )


@pytest.mark.parametrize("bad", [{"f": math.nan}, {"amplitude": 1.5}, {"f": 50.0}])
def test_the_lockstep_rig_refuses_a_bad_command_as_the_live_link_does(stack, bad):
    """The lockstep rig's commands go through the same LinkNode and CommandGate: the same decision."""
    board, node, commands, _, _ = stack
    roll(commands)
    wait_for(lambda: board.driver.state == p.State.ACTIVE, what="the field on")
    roll(commands, **bad)
    wait_for(lambda: board.driver.state == p.State.IDLE, timeout_s=5, what="STOP instead of the bad command")
    wait_for(lambda: node.detail.startswith("refused command"), what="the link's reason")
    values = {"f": 2.0, "heading": 0.3, "amplitude": 0.8, **bad}
    with LockstepRig(load_rig(), load_default(), seed=1) as rig:
        for _ in range(3):  # the driver's STATUS comes at its own rate
            rig.apply(FieldCommand(2.0, 0.3, 0.8))
            rig.tick()
        assert rig.driver_state == "ACTIVE" and rig.sim.backend.state == p.State.ACTIVE
        for _ in range(3):
            rig.apply(FieldCommand(values["f"], values["heading"], values["amplitude"]))
            rig.tick()
            assert rig.link.detail == node.detail and rig.sim.backend.state == p.State.IDLE
        assert rig.link.gate.refused == 3 and rig.sim.backend.rejected == 0  # refused at the link, never sent
        assert rig.driver_state == "IDLE"


def test_a_supervisor_stop_holds_until_the_supervisor_clears_it(stack):
    board, node, commands, supervisor, _ = stack
    roll(commands)
    wait_for(lambda: board.driver.state == p.State.ACTIVE, what="the field on")
    commands.put(FieldRequest(source="supervisor", reason="vision lost"))
    wait_for(lambda: board.driver.state == p.State.IDLE, what="the supervisor stop")
    keep_rolling(commands, board, 0.5)
    assert board.driver.state == p.State.IDLE and "vision lost" in node.gate.decide(time.monotonic()).reason
    supervisor.put(SupervisorStatus(safe=False))
    roll(commands)
    wait_for(lambda: board.driver.state == p.State.ACTIVE, what="the field back on after the clear")


def test_the_link_reconnects_with_a_fresh_handshake_and_never_resends_the_old_command(stack):
    board, node, commands, _, _ = stack
    roll(commands)
    wait_for(lambda: board.driver.state == p.State.ACTIVE, what="the field on")
    handshakes = node.session.counters.handshakes
    board.replug()
    wait_for(
        lambda: node.session.counters.handshakes > handshakes and node.session.connected, what="reconnect"
    )
    assert never(
        lambda: board.driver.state == p.State.ACTIVE, 0.5
    )  # the command from before was not replayed
    roll(commands)
    wait_for(lambda: board.driver.state == p.State.ACTIVE, what="a new command after reconnecting")


def test_a_firmware_reset_is_detected_and_the_old_command_dropped(stack):
    board, node, commands, _, _ = stack
    keep_rolling(commands, board, 0.5)
    board.reset()
    assert never(lambda: board.driver.state == p.State.ACTIVE, 1.0)  # the pre-reset command is never resent
    assert node.session.counters.resyncs >= 1 and node.session.connected


def test_teardown_sends_stop(stack):
    board, node, commands, _, _ = stack
    keep_rolling(commands, board, 0.2)
    assert board.driver.state == p.State.ACTIVE
    node.stopping.set()
    wait_for(lambda: board.driver.state == p.State.IDLE, what="STOP on teardown")
    assert board.driver.watchdog_trips == 0


def test_a_silent_port_is_reported_with_what_to_check(tmp_path, rig_and_bus):
    """Not a coil driver: the link keeps publishing FirmwareStatus that says so and names `cellbot rig check`."""
    rig, bus = rig_and_bus
    pty = PtyPort()  # nobody answers on it
    (tmp_path / "ttyCELLBOT").symlink_to(pty.path)
    node = LinkNode(rig, bus)
    statuses = bus.subscribe(FirmwareStatus, newest_only=True)
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    try:
        wait_for(
            lambda: (s := statuses.get(0.1)) is not None and "rig check" in s.detail, what="the diagnosis"
        )
        status = statuses.get(5.0)
        assert status.link == "handshake" and "the port is silent" in status.detail
        assert f"`cellbot rig check --port {tmp_path / 'ttyCELLBOT'}`" in status.detail
    finally:
        node.stopping.set()
        thread.join(10)
        pty.close()
