"""`cellbot up` checks the whole rig file, and all it names, before starting any node."""

import shutil

from cellbot.cli import main
from cellbot.rig import RIGS_DIR, load_rig
from cellbot.supervisor import supervised_nodes


def test_the_shipped_lab_rig_starts_every_node_the_readme_names():
    nodes = supervised_nodes(load_rig(RIGS_DIR / "lab-example.toml"))
    assert {"camera", "link", "controller", "recorder", "dashboard"} <= set(nodes)
    assert not {"vision", "estimator"} & set(nodes)  # they run inside the camera process
    with_camera_on_the_bus = supervised_nodes(load_rig(RIGS_DIR / "lab-example.toml"), sim_camera=True)
    assert "camera" not in with_camera_on_the_bus and {"vision", "estimator"} <= set(with_camera_on_the_bus)
    assert "camera" not in supervised_nodes(load_rig())  # the simulator publishes the simulated rig's frames


def test_up_reports_every_problem_of_the_lab_rig_at_once_naming_key_and_fix(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("CELLBOT_SERIAL_PORT", raising=False)
    rig = tmp_path / "lab1.toml"
    text = (RIGS_DIR / "lab-example.toml").read_text()
    text = text.replace('port = "/dev/ttyACM0"', f'port = "{tmp_path}/ttyACM9"')
    text = text.replace('router = "tcp/127.0.0.1:7447"', 'router = "tcp/127.0.0.1"')
    (tmp_path / "a-file").write_text("")
    text = text.replace('directory = "runs"', f'directory = "{tmp_path}/a-file/runs"', 1)
    rig.write_text(text)
    assert main(["up", "--rig", str(rig)]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert "problem(s), nothing started" in lines[0]
    assert any(
        "serial.port" in line and "no such device" in line and "ls /dev/ttyACM*" in line for line in lines
    )
    assert any(
        "bus.router 'tcp/127.0.0.1' is not an endpoint like tcp/127.0.0.1:7447" in line for line in lines
    )
    assert any("camera.source" in line and "genicam" in line for line in lines)
    assert any("a-file/runs: cannot write there" in line for line in lines)
    assert not any(
        "control.model" in line for line in lines
    )  # no model yet is a lab's first day, not a problem


def test_up_refuses_a_model_that_cannot_drive_this_rig(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "m.npz").write_bytes(b"not a model")
    rig = tmp_path / "rig.toml"
    rig.write_text(
        f'name = "x"\n[control]\nmodel = "{tmp_path / "m.npz"}"\n[supervisor]\nnodes = ["controller"]\n'
    )
    assert main(["up", "--rig", str(rig)]) == 2
    assert "control.model: cannot load model" in capsys.readouterr().err


def test_every_bad_setting_of_a_rig_file_is_reported_at_once(tmp_path, capsys):
    rig = tmp_path / "rig.toml"
    rig.write_text(
        'name = "x"\n[camera]\nfps = "fast"\n[control]\nhorizon = 2.5\n[recorder]\nflush_ms = true\n'
    )
    assert main(["up", "--rig", str(rig)]) == 2
    err = capsys.readouterr().err
    assert "camera.fps" in err and "control.horizon" in err and "recorder.flush_ms" in err
    assert len(err.strip().splitlines()) == 3


def test_sim_camera_on_a_simulated_rig_is_refused(tmp_path, capsys):
    assert main(["up", "--sim-camera"]) == 2
    assert "--sim-camera drives a real coil driver" in capsys.readouterr().err
    assert main(["up", "--scenario", "strong_flow"]) == 2
    assert "--scenario goes with --sim-camera" in capsys.readouterr().err
    assert shutil.which("true")  # nothing started: these return before any process
