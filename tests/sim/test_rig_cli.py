"""`cellbot sim`: a host reaches the simulated driver on the printed pty and its frames on the printed bus key."""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest
import serial

from cellbot import protocol as p
from cellbot.cli import main


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rig_file(tmp_path, port: int, name: str = "clitest"):
    path = tmp_path / "rig.toml"
    path.write_text(f'name = "{name}"\nsimulated = true\n[bus]\nrouter = "tcp/127.0.0.1:{port}"\n')
    return path


def test_cellbot_sim_serves_the_driver_on_the_printed_pty_and_publishes_frames_on_the_printed_key(tmp_path):
    from cellbot.bus.messages import Frame
    from cellbot.bus.zenoh_bus import Bus
    from cellbot.rig import load_rig

    rig_path = _rig_file(tmp_path, _free_tcp_port())
    cmd = [
        sys.executable,
        "-m",
        "cellbot.cli",
        "sim",
        "--rig",
        str(rig_path),
        "--duration",
        "20",
        "--fps",
        "5",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = [proc.stdout.readline() for _ in range(4)]
        printed = dict(line.split(": ", 1) for line in lines[1:3])
        assert printed["camera frames"].startswith("cellbot/clitest/camera/frame ")
        with Bus(load_rig(rig_path).bus, "test") as bus:
            frames = bus.subscribe(Frame)
            with serial.Serial(printed["serial port"].strip(), 500000, timeout=0.05) as port:
                port.write(p.encode(p.Hello(), 1))
                decoder, got = p.StreamDecoder(), []
                for _ in range(200):  # bounded: at most 200 reads of 50 ms
                    got += [i.message for i in decoder.feed(port.read(64)) if isinstance(i, p.Packet)]
                    if any(isinstance(m, p.Info) for m in got):
                        break
                assert any(isinstance(m, p.Info) for m in got), got
            frame = frames.get(timeout_s=15)
            assert frame is not None and frame.pixels.ndim == 2
        proc.terminate()  # SIGTERM, as a supervisor stops it: a clean stop, exit code 0
        assert proc.wait(timeout=30) == 0
        assert "cellbot sim: stopped after" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--scenario", "/no/such/scenario.toml"], "/no/such/scenario.toml"),
        (["--fps", "0"], "--fps is 0.0; give a frame rate above 0"),
        (["--duration", "-1"], "--duration is -1.0"),
        (["--rig", "/no/such/rig.toml"], "/no/such/rig.toml"),
    ],
)
def test_cellbot_sim_user_errors_are_one_line_with_the_fix(argv, message, capsys):
    assert main(["sim", "--bus", "off", "--duration", "0.1", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and err.startswith("cellbot sim: error: ")


def test_cellbot_sim_says_when_the_bus_endpoint_is_taken(tmp_path, capsys):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["sim", "--rig", str(_rig_file(tmp_path, port)), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert f"cannot listen on tcp/127.0.0.1:{port}" in err and "--bus off" in err and err.count("\n") == 1
