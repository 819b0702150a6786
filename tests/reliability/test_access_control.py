"""The shipped access-control file (host/rigs/acl-example.json5) with per-node credentials: only the
controller and the supervisor steer the coils. The link node runs in this process against the
firmware emulator on a pty; the router applies the ACL; every other identity is a client."""

import os
import secrets
import threading
import time

import pytest

from cellbot import protocol as p
from cellbot.bus.messages import FieldRequest, ModelUpdate, SupervisorStatus
from cellbot.bus.zenoh_bus import Bus, BusCredentialsError, BusUnavailable, zenoh_config
from cellbot.nodes.link import LinkNode
from cellbot.rig import RIGS_DIR, load_rig
from tests.host.test_link_node import Board, free_port, never, wait_for

IDENTITIES = ["supervisor", "link", "controller", "vision", "workflow"]


@pytest.fixture
def guarded(tmp_path):
    """(rig, board, link node, open_client(name)) with the ACL in force on the router."""
    credentials = tmp_path / "bus.credentials"
    credentials.write_text("".join(f"{name}:{secrets.token_hex(16)}\n" for name in IDENTITIES))
    credentials.chmod(0o600)
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(
        f'name = "acl{os.getpid()}"\n[bus]\nrouter = "tcp/127.0.0.1:{free_port()}"\n'
        f'access_control_file = "{RIGS_DIR / "acl-example.json5"}"\ncredentials_file = "{credentials}"\n'
        f'[serial]\nport = "{tmp_path / "ttyCELLBOT"}"\n'
    )
    rig = load_rig(rig_file)
    board = Board(tmp_path)
    with Bus(rig.bus, "supervisor", as_router=True) as router, Bus(rig.bus, "link") as link_bus:
        node = LinkNode(rig, link_bus)
        thread = threading.Thread(target=node.run, daemon=True)
        thread.start()
        clients = []

        def open_client(name, config=rig.bus):
            bus = Bus(config, name, connect_timeout_s=2.0)
            clients.append(bus)
            return bus

        try:
            wait_for(lambda: node.session.connected, what="the handshake")
            yield rig, board, node, router, open_client
        finally:
            node.stopping.set()
            thread.join(10)
            for bus in clients:
                bus.close()
            board.close()


def rolling(source="controller"):
    return FieldRequest(frequency_hz=2.0, heading_rad=0.3, amplitude=0.8, source=source)


def publish_for(publisher, msg_factory, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        publisher.put(msg_factory())
        time.sleep(0.02)


def test_only_the_controller_and_supervisor_identities_steer_the_coils(guarded):
    rig, board, node, router, open_client = guarded
    controller = open_client("controller").publisher(FieldRequest)
    intruder = open_client("vision").publisher(
        FieldRequest
    )  # a real node's identity, but not allowed to steer
    time.sleep(0.3)  # routes established
    spam = threading.Thread(target=publish_for, args=(intruder, lambda: rolling("controller"), 1.0))
    spam.start()
    assert never(
        lambda: board.driver.state == p.State.ACTIVE, 1.2
    )  # ...though it claims to be the controller
    spam.join()
    controller.put(rolling())
    wait_for(lambda: board.driver.state == p.State.ACTIVE, what="the controller's command on the coils")
    router.publisher(FieldRequest).put(FieldRequest(source="supervisor", reason="test stop"))
    wait_for(lambda: board.driver.state == p.State.IDLE, what="the supervisor's stop")


def test_a_forged_supervisor_release_is_dropped(guarded):
    rig, board, node, router, open_client = guarded
    router.publisher(FieldRequest).put(FieldRequest(source="supervisor", reason="vision lost"))
    wait_for(lambda: node.gate.held, what="the supervisor hold")
    forger = open_client("vision").publisher(SupervisorStatus)
    controller = open_client("controller").publisher(FieldRequest)
    time.sleep(0.3)
    stop = threading.Event()
    threading.Thread(
        target=lambda: [controller.put(rolling()) or time.sleep(0.02) for _ in iter(stop.is_set, True)],
        daemon=True,
    ).start()
    try:
        publish_for(forger, lambda: SupervisorStatus(safe=False), 1.0)
        assert never(lambda: board.driver.state == p.State.ACTIVE, 0.3) and node.gate.held == "vision lost"
        router.publisher(SupervisorStatus).put(SupervisorStatus(safe=False))  # the real supervisor releases
        wait_for(lambda: board.driver.state == p.State.ACTIVE, what="the field on after the real release")
    finally:
        stop.set()


def test_only_operators_hand_the_controller_a_model(guarded):
    rig, board, node, router, open_client = guarded
    received = router.subscribe(ModelUpdate)
    intruder = open_client("vision").publisher(ModelUpdate)
    operator = open_client("workflow").publisher(ModelUpdate)  # `cellbot learn fit --rig`
    time.sleep(0.3)
    publish_for(intruder, lambda: ModelUpdate(path="/tmp/evil.npz", source="learn fit"), 0.5)
    assert received.get(timeout_s=0.3) is None
    operator.put(ModelUpdate(path="/tmp/m.npz", source="learn fit"))
    got = received.get(timeout_s=5.0)
    assert got is not None and got.path == "/tmp/m.npz"


def test_strangers_cannot_join_the_bus(guarded, tmp_path):
    rig, board, node, router, open_client = guarded
    with pytest.raises(BusCredentialsError, match="no entry for node 'intruder'"):
        open_client("intruder")
    wrong = tmp_path / "wrong.credentials"
    wrong.write_text("controller:not-the-password\n")
    with pytest.raises(BusUnavailable, match="credentials"):
        open_client("controller", config=_with(rig.bus, credentials_file=str(wrong)))
    with pytest.raises(BusUnavailable):
        open_client("controller", config=_with(rig.bus, credentials_file=""))


@pytest.mark.parametrize(
    "change, words",
    [
        ({"credentials_file": ""}, "bus.credentials_file is empty"),
        (
            {"access_control_file": "/nonexistent/acl.json5"},
            "bus.access_control_file /nonexistent/acl.json5: cannot read",
        ),
        ({"credentials_file": "BADLINE"}, "line 1: expected `name:password`"),
    ],
)
def test_bad_access_control_settings_are_one_clear_error(tmp_path, change, words):
    bad = tmp_path / "bad.credentials"
    bad.write_text("supervisor\n")
    config = _with(
        load_rig().bus,
        access_control_file=str(RIGS_DIR / "acl-example.json5"),
        credentials_file=str(tmp_path / "ok.credentials"),
    )
    (tmp_path / "ok.credentials").write_text("supervisor:x\n")
    if change.get("credentials_file") == "BADLINE":
        change = {"credentials_file": str(bad)}
    with pytest.raises(BusCredentialsError, match=words.replace("`", ".")):
        zenoh_config(_with(config, **change), as_router=True, node="supervisor")


def _with(config, **changes):
    import dataclasses

    return dataclasses.replace(config, **changes)
