"""Bad or careless command lines, as a new user types them, through the real `cellbot` entry point.

Every case must exit with code 2 and one line on stderr that names the file or option at fault,
show no traceback, and leave every file as it was (nothing clobbered, nothing half-written).
Each runs in-process (`cellbot.cli.main`); none needs a live stack, and all are refused before a
simulated rig would start moving.
"""

import hashlib
import socket
import time
import zipfile

import cv2
import numpy as np
import pytest

from cellbot.bus.messages import FieldRequest, JobStatus, ReferencePoint, RobotState
from cellbot.bus.zenoh_bus import Bus
from cellbot.cli import main
from cellbot.learning import CellbotModel, Dataset
from cellbot.nodes.controller import ControllerNode
from cellbot.rig import load_rig
from cellbot.workflow.bus_session import JOB_SERVICE, JobReply
from cellbot.workflow.jobs import JobSpec, PathSpec
from cellbot.workflow.runlog import RunLog


def _circular_dataset(rig: str = "sim") -> Dataset:
    """A circular-training run of a known linear actuation map (the default scenario's scale)."""
    heading = np.tile(np.arange(80) * 2 * np.pi / 80, 5)
    frequency = np.repeat([1.0, 2.0, 3.0, 4.0, 5.0], 80)
    u = frequency[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
    velocity = u @ np.array([[0.0, -5.0], [5.0, 0.0]]).T + np.random.default_rng(0).normal(0, 0.3, u.shape)
    time_s = np.arange(len(u)) * 0.1
    return Dataset.from_arrays(
        time_s,
        np.cumsum(velocity * 0.1, axis=0),
        frequency,
        heading,
        velocity,
        metadata={"rig": rig, "sources": ["synthetic"]},
    )


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """One folder of good and bad inputs, made once; each test copies nothing and must change nothing."""
    d = tmp_path_factory.mktemp("inputs")
    dataset = _circular_dataset()
    dataset.save(d / "d.npz")
    CellbotModel.fit(dataset, with_gp=False).save(d / "m.npz")
    good = (d / "d.npz").read_bytes()
    (d / "trunc.npz").write_bytes(good[: len(good) // 3])
    with zipfile.ZipFile(d / "d.npz") as z:  # one bit flipped inside the stored frequency_hz array
        info = z.getinfo("frequency_hz.npy")
    flipped = bytearray(good)
    flipped[info.header_offset + 30 + len(info.filename) + 200] ^= 0x01
    (d / "flip.npz").write_bytes(bytes(flipped))
    cv2.imwrite(str(d / "image.png"), np.zeros((16, 16), np.uint8))
    (d / "header_only.csv").write_text("x_um,y_um\n")
    (d / "far.csv").write_text("x_um,y_um\n0,0\n1e7,0\n")
    np.save(d / "legacy.npy", np.ones((40, 7)))
    log = RunLog(metadata={"kind": "circular", "rig": "sim", "name": "c", "dt_s": 0.1})
    log.save(d / "c.run.npz")
    (d / "existing.npz").write_bytes(b"keep me")
    (d / "folder").mkdir()
    (d / "earlier_demo").mkdir()
    (d / "earlier_demo" / "summary.json").write_text("{}")
    for name, text in {
        "nan_dt.toml": "[control]\ndt_s = nan\n",
        "nan_fps.toml": "[camera]\nfps = nan\n",
        "nan_q.toml": "[control]\nq = nan\n",
        "workspace.toml": "[workspace]\nx_um = [5.0, -5.0]\n",
        "runaway.toml": "[safety]\nrunaway_distance_um = -1.0\n",
    }.items():
        (d / name).write_text(f'name = "bad"\n{text}')
    return d


T = ["track", "--model", "{d}/m.npz"]
FIT = ["learn", "fit", "{d}/d.npz"]
COLLECT = ["collect", "circular"]
CASES = {
    # damaged or wrong files
    "truncated npz": (["learn", "fit", "{d}/trunc.npz", "--out", "{d}/new.npz"], ["trunc.npz", "damaged"]),
    "bit-flipped npz": (["learn", "fit", "{d}/flip.npz", "--out", "{d}/new.npz"], ["flip.npz", "damaged"]),
    "png as dataset": (
        ["learn", "fit", "{d}/image.png", "--out", "{d}/new.npz"],
        ["image.png", "not a numpy"],
    ),
    "png as model": (T[:2] + ["{d}/image.png", "--out", "{d}/t.npz"], ["image.png"]),
    "missing dataset": (
        ["learn", "fit", "{d}/nope.npz", "--out", "{d}/new.npz"],
        ["nope.npz", "no such file"],
    ),
    "folder as dataset": (["learn", "eval", "{d}/m.npz", "{d}/folder"], ["folder"]),
    "npz to import-legacy": (
        ["data", "import-legacy", "{d}/d.npz", "--out", "{d}/new.npz"],
        ["d.npz", ".npz archive"],
    ),
    "report on a circular log": (["report", "{d}/c.run.npz", "--out", "{d}/rep"], ["c.run.npz", "circular"]),
    "header-only path CSV": (
        T + ["--path", "{d}/header_only.csv", "--out", "{d}/t.npz"],
        ["header_only.csv"],
    ),
    "bare array as dataset": (
        ["learn", "eval", "{d}/m.npz", "{d}/legacy.npy"],
        ["legacy.npy", "import-legacy"],
    ),
    # options out of range or not finite
    "--seed -1 (fit)": (FIT + ["--out", "{d}/new.npz", "--seed", "-1"], ["--seed"]),
    "--seed -1 (track)": (T + ["--out", "{d}/t.npz", "--seed", "-1"], ["--seed"]),
    "--max-lag-s -2": (FIT + ["--out", "{d}/new.npz", "--max-lag-s", "-2"], ["--max-lag-s"]),
    "--f-max-hz 0": (FIT + ["--out", "{d}/new.npz", "--f-max-hz", "0"], ["--f-max-hz"]),
    "--seed x (cv)": (["learn", "cv", "{d}/d.npz", "--seed", "x"], ["--seed", "integer"]),
    "--um-per-px 0": (
        ["data", "import-legacy", "{d}/legacy.npy", "--out", "{d}/new.npz", "--um-per-px", "0"],
        ["--um-per-px"],
    ),
    "--min-distance nan": (
        ["learn", "refine", "{d}/m.npz", "{d}/d.npz", "--out", "{d}/new.npz", "--min-distance", "nan"],
        ["--min-distance"],
    ),
    "--sweeps 0": (COLLECT + ["--out", "{d}/new.npz", "--sweeps", "0"], ["--sweeps"]),
    "--sweeps 1000000": (COLLECT + ["--out", "{d}/new.npz", "--sweeps", "1000000"], ["--sweeps", "20"]),
    "--recentre-radius-um nan": (
        COLLECT + ["--out", "{d}/new.npz", "--recentre-radius-um", "nan"],
        ["radius"],
    ),
    "--speed nan (track)": (T + ["--out", "{d}/t.npz", "--speed", "nan"], ["--speed", "not finite"]),
    "--speed -3 (iterate)": (
        ["iterate", "--model", "{d}/m.npz", "--out", "{d}/new.npz", "--speed", "-3"],
        ["--speed"],
    ),
    "--speed nan (demo)": (["demo", "--out", "{d}/demo", "--speed", "nan"], ["--speed"]),
    "--speed nan (replay)": (["replay", "{d}/x.mcap", "--speed", "nan"], ["--speed"]),
    "--speed 1000 (unreachable)": (
        T + ["--out", "{d}/t.npz", "--speed", "1000"],
        ["--speed", "reaches at most"],
    ),
    "--size 0": (T + ["--out", "{d}/t.npz", "--size", "0"], ["--size"]),
    "--fps nan (sim)": (["sim", "--bus", "off", "--fps", "nan"], ["--fps"]),
    "--seed -1 (sim)": (["sim", "--bus", "off", "--seed", "-1"], ["--seed"]),
    "--seconds -1 (status)": (["status", "--seconds", "-1"], ["--seconds"]),
    "not hex (protocol)": (["protocol", "decode", "zz"], ["not hex"]),
    # guards: workspace bounds and job limits
    "--size 1e6": (T + ["--out", "{d}/t.npz", "--size", "1e6"], ["workspace", "--size"]),
    "target 1e7 um away": (T + ["--path", "{d}/far.csv", "--out", "{d}/t.npz"], ["far.csv", "workspace"]),
    "path of 11 hours": (
        T + ["--out", "{d}/t.npz", "--size", "10", "--speed", "0.002"],
        ["3600 s", "--speed"],
    ),
    # rig-file settings that are not finite or out of range
    "dt_s = nan": (["up", "--rig", "{d}/nan_dt.toml"], ["nan_dt.toml", "dt_s", "not finite"]),
    "fps = nan": (["up", "--rig", "{d}/nan_fps.toml"], ["nan_fps.toml", "fps", "not finite"]),
    "q = nan": (["up", "--rig", "{d}/nan_q.toml"], ["nan_q.toml", "q = nan"]),
    "workspace min > max": (["up", "--rig", "{d}/workspace.toml"], ["workspace", "x_um"]),
    "runaway_distance_um < 0": (["up", "--rig", "{d}/runaway.toml"], ["runaway_distance_um"]),
    # outputs: never an input, never a folder or an unwritable place, never an existing file without --force
    "fit --out its dataset": (FIT + ["--out", "{d}/d.npz"], ["--out", "input"]),
    "iterate --out its model": (
        ["iterate", "--model", "{d}/m.npz", "--out", "{d}/m.npz"],
        ["--out", "input"],
    ),
    "refine --out its model": (
        ["learn", "refine", "{d}/m.npz", "{d}/d.npz", "--out", "{d}/m.npz"],
        ["--out", "input"],
    ),
    "import-legacy --out its file": (
        ["data", "import-legacy", "{d}/legacy.npy", "--out", "{d}/legacy.npy"],
        ["--out", "input"],
    ),
    "fit --out existing": (FIT + ["--out", "{d}/existing.npz"], ["existing.npz", "--force"]),
    "collect --out existing": (COLLECT + ["--out", "{d}/existing.npz"], ["existing.npz", "--force"]),
    "import-legacy --out existing": (
        ["data", "import-legacy", "{d}/legacy.npy", "--out", "{d}/existing.npz"],
        ["--force"],
    ),
    "track --out existing": (T + ["--out", "{d}/existing.npz"], ["existing.npz", "--force"]),
    "iterate --out existing": (["iterate", "--model", "{d}/m.npz", "--out", "{d}/existing.npz"], ["--force"]),
    "demo --out an earlier demo": (["demo", "--out", "{d}/earlier_demo"], ["earlier_demo", "--force"]),
    "track --out /proc": (T + ["--out", "/proc/t.npz"], ["/proc/t.npz", "cannot write"]),
    "collect --out /proc": (COLLECT + ["--out", "/proc/c.npz"], ["/proc/c.npz", "cannot write"]),
    "fit --out /proc": (FIT + ["--out", "/proc/m.npz"], ["/proc/m.npz", "cannot write"]),
    "track --out a folder": (T + ["--out", "{d}/folder"], ["folder", "is a folder"]),
    "collect --out a folder": (COLLECT + ["--out", "{d}/folder"], ["folder", "is a folder"]),
    "demo --out a file": (["demo", "--out", "{d}/existing.npz"], ["existing.npz", "is a file"]),
    "track --out under a file": (T + ["--out", "{d}/existing.npz/t.npz"], ["existing.npz", "not a folder"]),
}


def _snapshot(folder):
    return {
        p.relative_to(folder): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
        for p in sorted(folder.rglob("*"))
    }


@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_input_is_one_line_naming_the_offender_and_changes_no_file(files, capsys, case):
    argv, words = CASES[case]
    before = _snapshot(files)
    try:
        code = main([a.format(d=files) for a in argv])
    except SystemExit as exc:  # a bad option: argparse exits, as the installed `cellbot` does
        code = exc.code
    err = capsys.readouterr().err.strip()
    assert code == 2, (code, err)
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for word in words:
        assert word in err, err
    assert _snapshot(files) == before, "a refused command changed the files"


def test_an_unexpected_error_is_one_line_and_debug_shows_the_traceback(files, capsys, monkeypatch):
    def broken(args):
        raise RuntimeError("a bug")

    monkeypatch.setattr("cellbot.protocol.cli._info", broken)
    argv = ["protocol", "info"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert (
        len(err.strip().splitlines()) == 1
        and "internal error: RuntimeError: a bug" in err
        and "CELLBOT_DEBUG=1" in err
    )
    monkeypatch.setenv("CELLBOT_DEBUG", "1")
    assert main(argv) == 1
    assert "Traceback" in capsys.readouterr().err


def _live_rig(folder, extra=""):
    """A rig file of its own on a free port, and a linear model learned on it."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    CellbotModel.fit(_circular_dataset("jobs"), with_gp=False).save(folder / "m.npz")
    rig_file = folder / "rig.toml"
    rig_file.write_text(f'name = "jobs"\n[bus]\nrouter = "tcp/127.0.0.1:{port}"\n{extra}')
    return load_rig(rig_file)


def test_a_live_controller_refuses_bad_jobs_before_they_start_and_stays_up(files, tmp_path):
    """What a client that skips the CLI's checks could send: each refused with its reason, none
    started, and the node takes a good job afterwards."""
    rig = _live_rig(tmp_path)
    track = dict(kind="track", log_path=str(tmp_path / "t.npz"), model_path=str(tmp_path / "m.npz"))
    bad = {
        "cannot write in /proc": JobSpec(**{**track, "log_path": "/proc/t.npz"}),
        "is a folder": JobSpec(**{**track, "log_path": str(tmp_path)}),
        "at least two distinct points": JobSpec(**track, path=PathSpec(str(files / "header_only.csv"))),
        "workspace": JobSpec(**track, path=PathSpec(size_um=1e6)),
        "reaches at most": JobSpec(**track, path=PathSpec(speed_um_s=1000.0)),
        "image.png": JobSpec(**{**track, "model_path": str(files / "image.png")}),
    }
    with Bus(rig.bus, "controller", as_router=True) as bus, Bus(rig.bus, "workflow") as client:
        node = ControllerNode(rig, bus)
        node.setup()
        for reason, spec in bad.items():
            reply = JobReply.decode(client.request(JOB_SERVICE, spec.to_json().encode(), timeout_s=10.0))
            assert not reply.accepted and reason in reply.error, (reason, reply.error)
            node.step()
            assert node._job is None
        reply = JobReply.decode(
            client.request(JOB_SERVICE, JobSpec(**track).to_json().encode(), timeout_s=10.0)
        )
        assert reply.accepted, reply.error
    assert not (tmp_path / "t.npz").exists()


def test_a_live_controller_holds_the_field_off_for_a_reference_outside_the_workspace(tmp_path):
    """A dashboard path of 1e9 um: the closed loop refuses the point instead of chasing it."""
    rig = _live_rig(tmp_path, f'[control]\nmodel = "{tmp_path / "m.npz"}"\n')
    with Bus(rig.bus, "controller", as_router=True) as bus, Bus(rig.bus, "dashboard") as client:
        node = ControllerNode(rig, bus)
        node.setup()
        commands = bus.subscribe(FieldRequest)
        states, references = client.publisher(RobotState), client.publisher(ReferencePoint)
        seen = []
        for _ in range(100):
            states.put(
                RobotState(t_ns=time.monotonic_ns(), x_um=0.0, y_um=0.0, vx_um_s=0.0, vy_um_s=0.0, valid=True)
            )
            references.put(ReferencePoint(x_um=1e9, y_um=0.0))
            node.step()
            command = commands.get(timeout_s=5.0)
            seen.append((command.is_field_off, command.reason) if command else None)
            if command and command.reason.startswith("reference refused"):
                break
        assert command.is_field_off and "outside the workspace" in command.reason, seen
        assert all(stop for stop, _ in filter(None, seen)), seen  # never a field-on command


def test_a_live_controller_stops_a_runaway_job_and_says_why(tmp_path):
    """The job runs in the controller node: a cellbot that keeps moving away from the path while
    the model predicts it approaches ends the job as failed, field off, run log kept."""
    rig = _live_rig(tmp_path)
    spec = JobSpec(
        "track", str(tmp_path / "t.npz"), model_path=str(tmp_path / "m.npz"), path=PathSpec(size_um=30.0)
    )
    with Bus(rig.bus, "controller", as_router=True) as bus, Bus(rig.bus, "workflow") as client:
        node = ControllerNode(rig, bus)
        node.setup()
        jobs, commands = (
            client.subscribe(JobStatus, depth=1024),
            bus.subscribe(FieldRequest, newest_only=True),
        )
        states = client.publisher(RobotState)
        assert JobReply.decode(client.request(JOB_SERVICE, spec.to_json().encode(), timeout_s=10.0)).accepted
        ended = None
        for k in range(400):  # the path starts at its right tip and runs left; the cellbot runs right
            states.put(
                RobotState(
                    t_ns=time.monotonic_ns(), x_um=2.0 * k, y_um=0.0, vx_um_s=20.0, vy_um_s=0.0, valid=True
                )
            )
            node.step()
            while (status := jobs.get(0)) is not None:
                ended = status if status.state in ("done", "failed") else ended
            if ended:
                break
    assert (
        ended is not None
        and ended.state == "failed"
        and "runaway" in ended.error
        and "handedness" in ended.error
    )
    assert commands.get(timeout_s=5.0).is_field_off  # field off
    assert RunLog.load(tmp_path / "t.npz").metadata["stopped"] == ended.error
