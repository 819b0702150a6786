"""A lab's first day, on the shipped lab rig file, with the coil driver on a serial port.

`host/rigs/lab-example.toml` as shipped, with only what a lab (or this shared test machine)
changes: the serial port is a pty served by the Python firmware emulator standing in for
the board, the camera is simulated (`cellbot up --sim-camera`, driver bring-up), and the
bus, dashboard ports are free ones. Everything docs/lab-setup.md runs after flashing is
run here, as the user types it: `cellbot up`, `status`, `collect circular`, `learn fit
--rig` (the running controller picks the model up), `track`, `report`, and the
recording opened with the `mcap` library as Foxglove would. Real time, so the training
run is short and the path small.
"""

import dataclasses
import json
import os
import signal
import subprocess
import sys

import pytest
from mcap.reader import make_reader

from cellbot.bus.messages import NodeHeartbeat
from cellbot.bus.zenoh_bus import Bus
from cellbot.cli import main
from cellbot.nodes.controller import NO_MODEL
from cellbot.rig import RIGS_DIR, load_rig
from cellbot.sim import scenario as scenarios
from cellbot.sim.rig import RealTimeRunner, SimulatedRig

from .conftest import STARTUP_TIMEOUT_S, Stack, free_port, stop_up, wait_for

pytestmark = pytest.mark.slow
CAMERA = dict(width_px=640, height_px=480, stage_origin_x_px=320.0, stage_origin_y_px=240.0)


@pytest.fixture
def lab_day(tmp_path, monkeypatch):
    """The lab rig file as a lab copies it, an emulated board on a pty, and `cellbot up --sim-camera`."""
    monkeypatch.chdir(tmp_path)  # the rig file's relative paths (models/, runs/) are the lab's working folder
    board = RealTimeRunner(SimulatedRig.from_scenario(scenarios.load_default(), firmware="python"))
    scenario = scenarios.load_default()
    scenario = dataclasses.replace(scenario, camera=dataclasses.replace(scenario.camera, **CAMERA))
    (tmp_path / "small_camera.toml").write_text(scenario.to_toml())
    text = (RIGS_DIR / "lab-example.toml").read_text()
    for old, new in (
        ('port = "/dev/ttyACM0"', f'port = "{board.path}"'),
        ('router = "tcp/127.0.0.1:7447"', f'router = "tcp/127.0.0.1:{free_port()}"'),
        ("port = 8470", f"port = {free_port()}"),
    ):
        assert old in text
        text = text.replace(old, new)
    (tmp_path / "lab1.toml").write_text(text)
    log = open(tmp_path / "up.log", "w")
    board.start()
    up = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cellbot.cli",
            "up",
            "--rig",
            "lab1.toml",
            "--sim-camera",
            "--scenario",
            "small_camera.toml",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    rig = load_rig(tmp_path / "lab1.toml")
    try:
        router_port = int(rig.bus.router.rsplit(":", 1)[1])
        wait_for(
            lambda: Stack._listening(router_port) or up.poll() is not None, STARTUP_TIMEOUT_S, "the router"
        )
        assert up.poll() is None, (tmp_path / "up.log").read_text()[-3000:]
        yield rig, up
    finally:
        stop_up(up)
        log.close()
        board.close()


def test_first_day_no_model_collect_fit_track_report_and_a_recording_foxglove_opens(
    lab_day, tmp_path, capsys
):
    rig, up = lab_day
    assert not (tmp_path / "models" / "lab1.npz").exists()
    with Bus(rig.bus, "test") as bus:
        beats = bus.subscribe(NodeHeartbeat, suffix="controller", newest_only=True)

        def controller():
            """The controller's newest heartbeat (None if none came within 0.5 s)."""
            assert up.poll() is None, (tmp_path / "up.log").read_text()[-3000:]
            return beats.get(0.5)

        def idle_without_model():
            beat = controller()
            return beat is not None and beat.detail == f"idle: {NO_MODEL}"

        def closed_loop_with_model():
            beat = controller()
            return beat is not None and not beat.detail.startswith("idle") and not beat.warning

        wait_for(idle_without_model, STARTUP_TIMEOUT_S, "the controller idling without a model")

        def status_text() -> str:
            assert main(["status", "--rig", "lab1.toml"]) == 0
            return capsys.readouterr().out

        # the nodes start one after another: the link may still be coming up when the controller idles
        wait_for(
            lambda: "link connected" in status_text(), STARTUP_TIMEOUT_S, "the link to connect", poll_s=0.5
        )
        status = status_text()
        assert "  camera " not in status  # the simulator stands in for the camera node
        assert "link connected" in status and NO_MODEL in status

        assert (
            main(
                [
                    "collect",
                    "circular",
                    "--rig",
                    "lab1.toml",
                    "--out",
                    "data/circ.npz",
                    "--sweeps",
                    "1",
                    "--steps-per-sweep",
                    "24",
                ]
            )
            == 0
        )
        assert main(["learn", "fit", "data/circ.npz", "--out", "models/lab1.npz", "--rig", "lab1.toml"]) == 0
        assert "the running controller uses it now" in capsys.readouterr().out
        wait_for(closed_loop_with_model, 30, "the controller to pick the announced model up")

        assert (
            main(
                [
                    "track",
                    "--rig",
                    "lab1.toml",
                    "--model",
                    "models/lab1.npz",
                    "--path",
                    "lemniscate",
                    "--size",
                    "24",
                    "--out",
                    "runs/lemniscate.npz",
                ]
            )
            == 0
        )
        assert (
            main(["report", "runs/lemniscate.npz", "--model", "circular=models/lab1.npz", "--out", "report"])
            == 0
        )
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    tracking = next(iter(summary["tracking"].values()))
    print(
        f"\nlab day: lemniscate (24 um) mean error {tracking['mean_error_um']:.2f} um, "
        f"max {tracking['max_error_um']:.2f} um, {tracking['samples']} samples"
    )
    assert tracking["samples"] > 50 and tracking["mean_error_um"] < 15.0

    os.killpg(up.pid, signal.SIGTERM)
    up.wait(30)
    (recording,) = (tmp_path / "runs").glob("lab1-*.mcap")
    with open(recording, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        schemas = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert {
        "cellbot/lab1/state",
        "cellbot/lab1/controller/job",
        "cellbot/lab1/cmd/field",
        "cellbot/lab1/camera/frame",
    } <= set(schemas)  # what the README's Foxglove panels show
    for topic, schema in schemas.items():
        channel = next(c for c in summary.channels.values() if c.topic == topic)
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json", topic
    assert schemas["cellbot/lab1/camera/frame"].name == "foxglove.RawImage"
