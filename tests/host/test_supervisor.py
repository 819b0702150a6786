"""The supervisor's safe-stop rules (pure), `cellbot status` text, `cellbot up` refusals, the idle controller."""

import json
import re
import socket
import threading

import numpy as np

from cellbot.bus.messages import FieldRequest, FirmwareStatus, JobStatus, NodeHeartbeat, SupervisorStatus
from cellbot.bus.zenoh_bus import Bus
from cellbot.cli import main
from cellbot.learning.model import CellbotModel
from cellbot.nodes.controller import NO_MODEL, ControllerNode
from cellbot.rig import SafetySettings, load_rig
from cellbot.run_cli import set_once, status_record, status_report
from cellbot.supervisor import SafetyMonitor
from cellbot.workflow.bus_session import announce_model

NODES = ["link", "vision", "controller"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def healthy(now_s=10.0, **safety):
    monitor = SafetyMonitor(NODES, SafetySettings(**safety))
    for node in NODES:
        monitor.alive(node, True)
        monitor.heartbeat(node, now_s)
    monitor.firmware("connected", "")
    monitor.detection(True, 0)
    return monitor


def test_all_rules_hold_releases_the_field():
    verdict = healthy().evaluate(10.1)
    assert not verdict.safe and verdict.reason == "" and set(verdict.nodes.values()) == {"alive"}


def test_it_starts_safe_until_every_node_runs():
    monitor = SafetyMonitor(NODES)
    verdict = monitor.evaluate(0.0)
    assert verdict.safe and "waiting for node(s) link, vision, controller" in verdict.reason


def test_a_vanished_token_is_a_dead_node():
    monitor = healthy()
    monitor.alive("vision", False)
    verdict = monitor.evaluate(10.1)
    assert verdict.safe and "node vision died" in verdict.reason and verdict.nodes["vision"] == "dead"


def test_an_exited_process_is_a_dead_node_even_with_its_token():
    monitor = healthy()
    monitor.exited("controller", "exit code 2")
    assert "controller died (exit code 2)" in monitor.evaluate(10.1).reason


def test_a_node_without_heartbeat_is_silent():
    monitor = healthy(node_silent_ms=500)
    for node in ("link", "vision"):
        monitor.heartbeat(node, 10.6)
    verdict = monitor.evaluate(10.6)
    assert verdict.safe and "controller silent" in verdict.reason and verdict.nodes["controller"] == "silent"


def test_vision_lost_for_n_frames_stops_and_reacquiring_releases():
    monitor = healthy(vision_lost_frames=5)
    monitor.detection(False, 4)
    assert not monitor.evaluate(10.1).safe
    monitor.detection(False, 5)
    assert "vision lost the cellbot for 5 frames" in monitor.evaluate(10.1).reason
    monitor.detection(True, 0)
    assert not monitor.evaluate(10.1).safe


def test_vision_lost_is_ignored_when_the_rig_says_hold():
    monitor = healthy(on_vision_lost="hold")
    monitor.detection(False, 50)
    assert not monitor.evaluate(10.1).safe


def test_a_driver_that_is_not_connected_holds_the_field_off():
    monitor = healthy()
    monitor.firmware("refused", "definitions hash differs")
    assert "coil driver refused: definitions hash differs" in monitor.evaluate(10.1).reason


def test_the_simulator_exiting_stops_the_rig():
    monitor = healthy()
    monitor.exited("sim", "exit code 1")
    assert monitor.evaluate(10.1).reason == "sim exit code 1"


def test_status_report_shows_nodes_firmware_and_counters():
    rig = load_rig()
    sup = SupervisorStatus(safe=True, reason="vision lost the cellbot for 5 frames", nodes={"link": "alive"})
    fw = FirmwareStatus(
        link="connected", state="IDLE", counters={"driver": {"crc_errors": 0}, "link": {"nacks": 1}}
    )
    text = status_report(rig, sup, fw, {"link": NodeHeartbeat(node="link", loop_hz=190.0)}, {"link": True})
    assert "SAFE STOP (vision lost" in text and "link" in text and "190.0 Hz" in text
    assert "state IDLE" in text and "crc_errors 0" in text
    assert "not seen" in status_report(rig, None, None, {}, {})


def test_status_does_not_blame_a_link_that_runs():
    rig = load_rig()
    sup = SupervisorStatus(safe=True, reason="waiting for node(s) link", nodes={"link": "starting"})
    assert "is the link running?" in status_report(rig, sup, None, {}, {})
    text = status_report(rig, sup, None, {}, {"link": True})
    assert (
        "is the link running?" not in text
        and "the link node runs but has published no FirmwareStatus" in text
    )


def test_status_json_has_supervisor_nodes_firmware_and_job():
    rig = load_rig()
    sup = SupervisorStatus(safe=False, nodes={"link": "alive", "controller": "alive"})
    fw = FirmwareStatus(link="connected", state="ACTIVE", frequency_hz=2.0)
    job = JobStatus(job_id="abc", state="running", kind="track", k=3, total=10)
    record = status_record(
        rig,
        sup,
        fw,
        job,
        {"link": NodeHeartbeat(node="link", loop_hz=190.0, priority="SCHED_FIFO 20", deadline_misses=1)},
        {"link": True},
    )
    assert json.loads(json.dumps(record)) == record
    assert record["supervisor"] == {"safe": False, "reason": "", "priority": ""}
    assert record["nodes"]["link"] == {
        "state": "alive",
        "loop_hz": 190.0,
        "detail": "",
        "priority": "SCHED_FIFO 20",
        "deadline_misses": 1,
    }
    assert record["nodes"]["controller"]["loop_hz"] is None
    assert record["firmware"]["state"] == "ACTIVE" and record["firmware"]["frequency_hz"] == 2.0
    assert record["job"] == {
        "job_id": "abc",
        "state": "running",
        "kind": "track",
        "k": 3,
        "total": 10,
        "log_path": "",
        "error": "",
    }
    empty = status_record(rig, None, None, None, {}, {})
    assert empty["supervisor"] is None and empty["firmware"] is None and empty["job"] is None


def test_up_refuses_unknown_nodes(tmp_path, capsys):
    rig = tmp_path / "rig.toml"
    rig.write_text('name = "x"\n[supervisor]\nnodes = ["link", "teleporter"]\n')
    assert main(["up", "--rig", str(rig)]) == 2
    assert "unknown node(s) teleporter" in capsys.readouterr().err


def test_up_refuses_a_real_rig_without_a_serial_port(tmp_path, capsys):
    rig = tmp_path / "rig.toml"
    rig.write_text('name = "x"\nsimulated = false\n[supervisor]\nnodes = ["link"]\n')
    assert main(["up", "--rig", str(rig)]) == 2
    assert "serial.port is empty" in capsys.readouterr().err


def _controller_rig(tmp_path, control: str = ""):
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(f'name = "x"\n[bus]\nrouter = "tcp/127.0.0.1:{free_port()}"\n[control]\n{control}')
    return load_rig(rig_file)


def _linear_model(path, rig="x"):
    headings = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    f = np.repeat([1.0, 2.0], 20)
    u = f[:, None] * np.column_stack([np.cos(headings), np.sin(headings)])
    CellbotModel.from_samples(u, 3.0 * u, "um/s", 5.0, metadata={"rig": rig}).save(path)


def test_controller_without_a_model_idles_with_the_field_off_and_says_what_to_do(tmp_path):
    for control in ("", f'model = "{tmp_path / "models" / "lab1.npz"}"\n'):  # none, or not learned yet
        rig = _controller_rig(tmp_path, control)
        with Bus(rig.bus, "controller", as_router=True) as bus:
            node = ControllerNode(rig, bus)
            inbox = bus.subscribe(FieldRequest)
            node.setup()
            node.step()
            command = inbox.get(timeout_s=5.0)
            assert command is not None and command.is_field_off
            assert command.reason == f"controller idle: {NO_MODEL}" and NO_MODEL in node.detail
            assert NO_MODEL == "no model yet: run collect circular, then learn fit"


def test_controller_refuses_an_unreadable_or_foreign_model_without_dying(tmp_path):
    (tmp_path / "bad.npz").write_bytes(b"not a model")
    _linear_model(tmp_path / "other.npz", rig="another-rig")
    for name, expected in (
        ("bad.npz", "cannot load model .*bad.npz"),
        ("other.npz", "learned on rig 'another-rig'"),
    ):
        rig = _controller_rig(tmp_path, f'model = "{tmp_path / name}"\n')
        with Bus(rig.bus, "controller", as_router=True) as bus:
            node = ControllerNode(rig, bus)
            assert (
                node.mpc is None
                and re.search(expected, node.warning)
                and node.warning.startswith("model refused")
            )


def test_a_model_announced_on_the_bus_is_picked_up_by_the_running_controller(tmp_path):
    rig = _controller_rig(tmp_path, f'model = "{tmp_path / "lab1.npz"}"\n')
    with Bus(rig.bus, "controller", as_router=True) as bus:
        node = ControllerNode(rig, bus)
        node.setup()
        node.step()
        assert node.mpc is None and NO_MODEL in node.detail
        _linear_model(tmp_path / "lab1.npz")
        said = announce_model(rig, str(tmp_path / "lab1.npz"))
        assert said.startswith("announced on cellbot/x/model")
        node.step()
        assert node.mpc is not None and node.warning == ""
        assert node.detail == "no valid robot state"  # closed loop now, waiting for a state
    assert "no `cellbot up` runs rig x" in announce_model(rig, str(tmp_path / "lab1.npz"))


def test_a_second_stop_signal_inside_the_first_ones_set_returns_at_once():
    """Ctrl-C twice: the second handler runs on the same thread while the first holds the Event's lock."""
    event = threading.Event()
    stop = set_once(event)
    stop()
    returned = threading.Event()

    def second_signal_inside_set():
        with event._cond:  # what the first handler's set() holds while the second signal lands
            stop()
            returned.set()

    threading.Thread(target=second_signal_inside_set, daemon=True).start()
    assert returned.wait(5.0) and event.is_set()
