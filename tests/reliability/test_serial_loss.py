"""The serial port vanishes, the board resets: the link reports it, the supervisor holds the rig
safe, and commands resume only after a fresh handshake. The supervisor (its real watch loop, as
the bus router) and the link node run in this process against the firmware emulator on a pty
(tests/host/test_link_node.py's Board); figures are printed (run with -s).
"""

import os
import threading
import time

import pytest

from cellbot import protocol as p
from cellbot.bus.messages import FieldRequest, FirmwareStatus, SupervisorStatus
from cellbot.bus.zenoh_bus import Bus
from cellbot.nodes.link import LinkNode
from cellbot.rig import load_rig
from cellbot.sim.emulator import FirmwareEmulator
from cellbot.sim.pty_port import PtyPort
from cellbot.supervisor import Supervisor
from tests.host.test_link_node import Board, free_port, never, wait_for

pytestmark = pytest.mark.realtime  # on the wall clock: `make test-load` runs it under load


class LinkOnlySupervisor(Supervisor):
    """The supervisor's rules and loop; the link node runs in the test instead of as a child."""

    def _start_children(self) -> None:
        pass


class RecordingEmulator(FirmwareEmulator):
    """Remembers every message the host sent, in order."""

    def __init__(self):
        super().__init__()
        self.received: list[str] = []
        self._decoder = p.StreamDecoder()

    def write(self, data: bytes) -> None:
        self.received += [i.message.DEF.name for i in self._decoder.feed(data) if isinstance(i, p.Packet)]
        super().write(data)


@pytest.fixture
def rig_parts(tmp_path):
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(
        f'name = "ser{os.getpid()}"\nsimulated = false\n[bus]\nrouter = "tcp/127.0.0.1:{free_port()}"\n'
        f'[serial]\nport = "{tmp_path / "ttyCELLBOT"}"\n[supervisor]\nnodes = ["link"]\n'
    )
    rig = load_rig(rig_file)
    supervisor = LinkOnlySupervisor(rig, rig_file)
    sup_thread = threading.Thread(target=supervisor.run, daemon=True)
    sup_thread.start()
    board = Board(tmp_path)
    time.sleep(0.3)
    with Bus(rig.bus, "link") as link_bus, Bus(rig.bus, "test") as bus:
        node = LinkNode(rig, link_bus)
        thread = threading.Thread(target=node.run, daemon=True)
        thread.start()
        verdicts = []
        bus.subscribe(SupervisorStatus, callback=lambda m: verdicts.append((time.monotonic(), m)))
        links = []
        bus.subscribe(FirmwareStatus, callback=lambda m: links.append((time.monotonic(), m.link)))
        commands = bus.publisher(FieldRequest)
        stop = threading.Event()

        def controller():  # 10 Hz, like the controller node
            while not stop.is_set():
                commands.put(
                    FieldRequest(frequency_hz=2.0, heading_rad=0.3, amplitude=0.8, source="controller")
                )
                time.sleep(0.1)

        threading.Thread(target=controller, daemon=True).start()
        try:
            wait_for(lambda: board.driver.state == p.State.ACTIVE, what="the field on")
            yield board, node, supervisor, verdicts, links
        finally:
            stop.set()
            node.stopping.set()
            thread.join(10)
            supervisor.stopping.set()
            sup_thread.join(10)
            board.close()


def unplug(board):
    """The USB cable out: the port vanishes (the board keeps running, unheard)."""
    with board.lock:
        board.pty.close()
        board.pty = PtyPort()
        board.port_link.unlink()


def plug(board, driver):
    """The cable back in: a board (fresh after its power-up) behind the same port name."""
    with board.lock:
        board.driver, board.t0 = driver, time.monotonic()
        board.port_link.symlink_to(board.pty.path)


def first_after(events, t0, predicate):
    return next((t - t0 for t, value in list(events) if t >= t0 and predicate(value)), None)


def test_a_vanished_port_holds_the_rig_safe_until_a_fresh_handshake(rig_parts):
    board, node, supervisor, verdicts, links = rig_parts
    handshakes = node.session.counters.handshakes
    t0 = time.monotonic()
    unplug(board)
    wait_for(lambda: node.port is None, what="the link to notice")
    wait_for(
        lambda: first_after(verdicts, t0, lambda v: v.safe and "coil driver" in v.reason) is not None,
        what="the supervisor's safe stop",
    )
    reported_s = first_after(links, t0, lambda link: link == "disconnected")
    held_s = first_after(verdicts, t0, lambda v: v.safe and "coil driver" in v.reason)
    print(
        f"\nport vanished: link reported it after {1000 * reported_s:.0f} ms, supervisor safe after {1000 * held_s:.0f} ms"
    )
    time.sleep(0.6)  # the reopen attempts keep failing: still safe
    assert supervisor.verdict.safe and "coil driver disconnected" in supervisor.verdict.reason
    assert board.driver.state == p.State.FAULT  # the unplugged board's own watchdog turned its field off
    plug(board, RecordingEmulator())
    wait_for(lambda: board.driver.state == p.State.ACTIVE, what="commands after reconnecting")
    assert node.session.counters.handshakes > handshakes
    received = board.driver.received
    assert received[0] == "HELLO" and received.index("STOP") < received.index("SET_ROLLING")
    wait_for(lambda: not supervisor.verdict.safe, what="the supervisor's release")


def test_a_board_reset_is_detected_and_answered_with_a_new_handshake(rig_parts):
    board, node, supervisor, verdicts, links = rig_parts
    # A reset shows as the uptime going back: the host must have heard the old board's uptime first.
    wait_for(lambda: node.session.last_status is not None, what="the first STATUS")
    resyncs = node.session.counters.resyncs
    t0 = time.monotonic()
    with board.lock:
        board.driver, board.t0 = RecordingEmulator(), time.monotonic()  # the board rebooted
    wait_for(lambda: node.session.counters.resyncs > resyncs, what="the reset detected")
    detected_s = time.monotonic() - t0
    # The new board may be ACTIVE before the reset shows (it takes heartbeats): wait for the handshake's
    # first command instead.
    wait_for(lambda: "HELLO" in board.driver.received, what="the new handshake")
    hello = board.driver.received.index("HELLO")
    wait_for(lambda: "SET_ROLLING" in board.driver.received[hello:], what="the field back on")
    received = board.driver.received
    # Until the reset shows (the new board's first STATUS), the host cannot know of it, and what it sends in
    # that window (heartbeats; a fresh command if the controller's changed, say after a late period went
    # stale) reaches the new board. Once it knows: HELLO, then STOP before any command.
    assert received.index("STOP", hello) < received.index("SET_ROLLING", hello)
    before = received[:hello]
    print(
        f"\nboard reset: detected after {1000 * detected_s:.0f} ms (STATUS uptime went back; telemetry 100 ms); "
        f"before the handshake the new board got {before.count('HEARTBEAT')} heartbeats and "
        f"{len(before) - before.count('HEARTBEAT')} other frames"
    )
    assert never(lambda: node.session.state != "connected", 0.3)
