"""The recorder's MCAP log: round trip, a torn file still reads, SIGKILL loses < 1 s, replay,
Foxglove schemas on every channel, frames at a bounded rate, a full disk stops only the recording."""

import base64
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from cellbot.bus.messages import Frame, NodeHeartbeat, RobotState, SupervisorStatus
from cellbot.bus.zenoh_bus import Bus, BusConfig
from cellbot.nodes.recorder import LogError, LogWriter, RecorderNode, log_rig_file, message_type_for, read_log
from cellbot.nodes.replay import replay
from cellbot.rig import load_rig
from cellbot.run_cli import status_report
from cellbot.supervisor import SafetyMonitor


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_sample_log(path, n=50):
    log = LogWriter(path, rig_name="r", rig_file_text="name = 'r'\n")
    for i in range(n):
        log.write("cellbot/r/state", RobotState(t_ns=i, seq=i, x_um=float(i), valid=True).encode(), 1000 + i)
    log.write(
        "cellbot/r/camera/frame", Frame(5, 1, np.arange(6, dtype=np.uint8).reshape(2, 3)).encode(), 2000
    )
    log.write("cellbot/r/heartbeat/link", NodeHeartbeat(node="link").encode(), 2001)
    log.write("cellbot/r/something/else", b"\x01\x02", 2002)
    return log


def test_log_round_trip_keeps_bytes_types_and_the_rig_file(tmp_path):
    log = write_sample_log(tmp_path / "a.mcap")
    log.close()
    records = list(read_log(tmp_path / "a.mcap"))
    assert len(records) == 53
    states = [r for r in records if r.key == "cellbot/r/state"]
    assert [RobotState.decode(r.data).x_um for r in states] == [float(i) for i in range(50)]
    frame = next(r for r in records if r.schema == "Frame")
    np.testing.assert_array_equal(Frame.decode(frame.data).pixels, np.arange(6).reshape(2, 3))
    assert {r.key: r.schema for r in records}["cellbot/r/heartbeat/link"] == "NodeHeartbeat"
    assert {r.key: r.schema for r in records}["cellbot/r/something/else"] == ""
    assert log_rig_file(tmp_path / "a.mcap") == "name = 'r'\n"


def test_topics_map_to_their_message_types():
    assert message_type_for("state") is RobotState
    assert message_type_for("heartbeat/vision") is NodeHeartbeat
    assert message_type_for("camera/frame") is Frame
    assert message_type_for("no/such/topic") is None


@pytest.mark.parametrize("cut", [1, 7, 30, 200])
def test_a_log_torn_by_a_crash_reads_up_to_its_last_whole_record(tmp_path, cut):
    log = write_sample_log(tmp_path / "a.mcap")
    log.flush()  # no close: no summary, no footer, as after SIGKILL
    data = (tmp_path / "a.mcap").read_bytes()
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(data[: len(data) - cut])
    records = list(read_log(torn))
    assert 40 <= len(records) <= 53
    assert [RobotState.decode(r.data).x_um for r in records[:40]] == [float(i) for i in range(40)]


def test_a_file_that_is_not_a_log_is_refused_with_a_clear_error(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(LogError, match="not an MCAP log"):
        list(read_log(bad))
    with pytest.raises(LogError, match="cannot open"):
        list(read_log(tmp_path / "missing.mcap"))


def test_replay_publishes_in_order_and_skips_commands(tmp_path):
    log = LogWriter(tmp_path / "a.mcap", rig_name="old")
    log.write("cellbot/old/state", b"s1", 0)
    log.write("cellbot/old/cmd/field", b"c", 1_000_000)
    log.write("cellbot/old/supervisor/status", b"x", 2_000_000)
    log.write("cellbot/old/state", b"s2", 500_000_000)
    log.close()
    sent, sleeps = [], []
    counts = replay(
        tmp_path / "a.mcap",
        lambda k, d: sent.append((k, d)),
        rig="new",
        sleep=sleeps.append,
        clock=lambda: 0.0,
    )
    assert sent == [("cellbot/new/state", b"s1"), ("cellbot/new/state", b"s2")]
    assert counts.published == 2 and counts.skipped == 2
    assert sleeps == [pytest.approx(0.5)]
    everything = []
    replay(tmp_path / "a.mcap", lambda k, d: everything.append(k), include_commands=True, speed=0)
    assert len(everything) == 4
    with pytest.raises(ValueError, match="speed"):
        replay(tmp_path / "a.mcap", print, speed=-1)


def test_the_log_survives_sigkill_of_the_recorder_and_replays(tmp_path):
    port = free_port()
    rig = tmp_path / "rig.toml"
    rig.write_text(
        f'name = "rec{port}"\n[bus]\nrouter = "tcp/127.0.0.1:{port}"\n'
        f'[recorder]\ndirectory = "{tmp_path / "runs"}"\nflush_ms = 200\n'
    )
    config = BusConfig(rig=f"rec{port}", router=f"tcp/127.0.0.1:{port}")
    with Bus(config, "test", as_router=True) as bus:
        beats = bus.subscribe(NodeHeartbeat, suffix="recorder")
        proc = subprocess.Popen(
            [sys.executable, "-m", "cellbot.cli", "node", "recorder", "--rig", str(rig)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        try:
            deadline = time.monotonic() + 60
            while beats.get(0.2) is None:
                assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read().decode()[
                    -2000:
                ]
            pub = bus.publisher(RobotState)
            sent_at = {}
            for i in range(150):  # 3 s at 50 Hz
                msg = RobotState(x_um=float(i), valid=True)
                pub.put(msg)
                sent_at[msg.seq] = time.time_ns()
                time.sleep(0.02)
            kill_ns = time.time_ns()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
        (log_path,) = (tmp_path / "runs").glob("*.mcap")
        states = [RobotState.decode(r.data) for r in read_log(log_path) if r.key.endswith("/state")]
        assert states, "the killed recorder's log holds no state"
        seqs = [s.seq for s in states]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        lost_s = (kill_ns - sent_at[seqs[-1]]) * 1e-9
        print(
            f"\nrecorder SIGKILL: {len(states)} of 150 states kept, the newest sent {1000 * lost_s:.0f} ms before the kill"
        )
        assert lost_s < 1.0

        # ... and the torn log replays onto the bus
        received = bus.subscribe(RobotState, suffix="")
        with Bus(config, "replay") as player:
            time.sleep(0.5)
            counts = replay(log_path, player.put_raw, speed=0)
            time.sleep(0.5)
        got = received.drain()
        assert counts.published >= len(states)
        assert [s.x_um for s in got] == [s.x_um for s in states]


# ---- Foxglove: every channel has a schema it understands ------------------------------------

FOXGLOVE_IMAGE_FIELDS = {"timestamp", "frame_id", "width", "height", "encoding", "step", "data"}


def test_every_channel_has_a_json_schema_foxglove_reads_and_frames_are_raw_images(tmp_path):
    from mcap.reader import make_reader

    write_sample_log(tmp_path / "a.mcap").close()
    with open(tmp_path / "a.mcap", "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        messages = {channel.topic: message.data for _, channel, message in reader.iter_messages()}
    assert set(channels) == {
        "cellbot/r/state",
        "cellbot/r/camera/frame",
        "cellbot/r/heartbeat/link",
        "cellbot/r/something/else",
    }
    for topic, channel in channels.items():
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == "json" and schema.encoding == "jsonschema", topic
        definition = json.loads(schema.data)
        assert definition["type"] == "object" and definition["title"] == schema.name, topic
        payload = json.loads(messages[topic])  # standard JSON (no NaN tokens) with the schema's properties
        assert set(payload) <= set(definition["properties"]), topic
    image_schema = summary.schemas[channels["cellbot/r/camera/frame"].schema_id]
    assert image_schema.name == "foxglove.RawImage"
    image = json.loads(messages["cellbot/r/camera/frame"])
    assert FOXGLOVE_IMAGE_FIELDS <= set(image) and image["encoding"] == "mono8"
    assert (image["width"], image["height"], image["step"]) == (3, 2, 3)
    assert base64.b64decode(image["data"]) == bytes(range(6))
    assert json.loads(summary.schemas[channels["cellbot/r/state"].schema_id].data)["properties"]["x_um"][
        "type"
    ] == ["null", "number"]


def test_nan_travels_as_null_and_decodes_back_to_nan():
    data = RobotState(x_um=float("nan"), valid=False).encode()
    assert b"NaN" not in data and json.loads(data)["x_um"] is None
    assert math.isnan(RobotState.decode(data).x_um)


# ---- bounded frame rate, full disk ------------------------------------------------------------


def _recorder_rig(tmp_path, directory, **recorder):
    port = free_port()
    settings = "".join(f"{k} = {v}\n" for k, v in recorder.items())
    (tmp_path / "rig.toml").write_text(
        f'name = "rec{port}"\n[bus]\nrouter = "tcp/127.0.0.1:{port}"\n'
        f'[recorder]\ndirectory = "{directory}"\nflush_ms = 50\n{settings}'
    )
    return load_rig(tmp_path / "rig.toml")


class RecorderInThread:
    """A RecorderNode on its own bus session in a thread, beside a router session for the test."""

    def __init__(self, rig):
        self.router = Bus(rig.bus, "test", as_router=True)
        self.session = Bus(rig.bus, "recorder")
        self.node = RecorderNode(rig, self.session)
        self.thread = threading.Thread(target=self.node.run, daemon=True)

    def __enter__(self):
        self.thread.start()
        beats = self.router.subscribe(NodeHeartbeat, suffix="recorder")
        assert beats.get(timeout_s=30) is not None
        return self

    def __exit__(self, *exc):
        self.node.stopping.set()
        self.thread.join(10)
        self.session.close()
        self.router.close()


def test_frames_are_recorded_at_the_bounded_rate(tmp_path):
    rig = _recorder_rig(tmp_path, tmp_path / "runs", frame_rate_hz=4.0, min_free_mb=0)
    assert load_rig().recorder.frame_rate_hz == 1.0  # the default is bounded
    with RecorderInThread(rig) as rec:
        frames = rec.router.publisher(Frame)
        started = time.monotonic()
        for _ in range(40):
            frames.put(Frame(0, 0, np.zeros((8, 8), np.uint8)))
            time.sleep(0.02)
        elapsed_s = time.monotonic() - started
        time.sleep(0.3)
    kept = [r for r in read_log(rec.node.path) if r.schema == "Frame"]
    assert 1 <= len(kept) <= 4.0 * elapsed_s + 1  # 40 frames offered, at most one per 1/4 s kept


@pytest.fixture
def small_disk(tmp_path):
    """A 3 MB tmpfs: a real file system that fills up (needs root and mount permission)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    result = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mount)], capture_output=True
    )
    if result.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({result.stderr.decode().strip() or 'not root'})")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_nearly_full_disk_stops_recording_cleanly_and_the_node_runs_on(tmp_path, small_disk):
    rig = _recorder_rig(tmp_path, small_disk / "runs", frame_rate_hz=1000.0, min_free_mb=1)
    with RecorderInThread(rig) as rec:
        beats = rec.router.subscribe(NodeHeartbeat, suffix="recorder", depth=1000)
        frames, states = rec.router.publisher(Frame), rec.router.publisher(RobotState)
        pixels = np.random.default_rng(0).integers(
            0, 255, (400, 500), dtype=np.uint8
        )  # 200 kB, base64 267 kB
        for i in range(30):  # 8 MB offered to a 3 MB disk
            states.put(RobotState(x_um=float(i), valid=True))
            frames.put(Frame(i, i, pixels))
            time.sleep(0.05)
        deadline = time.monotonic() + 10
        while not rec.node.warning and time.monotonic() < deadline:
            time.sleep(0.05)
        assert rec.node.warning.startswith("recording stopped: only") and "min_free_mb" in rec.node.warning
        warned = [b for b in beats.drain() if b.warning]
        assert warned and warned[-1].warning == rec.node.warning  # what the supervisor logs and reports
        assert rec.thread.is_alive() and rec.node.log is None
        size = rec.node.path.stat().st_size
        states.put(RobotState(x_um=99.0, valid=True))
        time.sleep(0.3)
        assert rec.node.path.stat().st_size == size  # nothing more is written
    records = list(read_log(rec.node.path))
    assert [RobotState.decode(r.data).x_um for r in records if r.key.endswith("/state")][:3] == [
        0.0,
        1.0,
        2.0,
    ]
    assert shutil.disk_usage(small_disk).free > 0


def test_a_disk_full_at_start_records_nothing_and_says_so(tmp_path, small_disk):
    rig = _recorder_rig(tmp_path, small_disk / "runs", min_free_mb=10)
    with RecorderInThread(rig) as rec:
        assert rec.node.log is None and "recording stopped: only" in rec.node.warning
        assert rec.thread.is_alive()
    assert not rec.node.path.exists()


def test_the_supervisor_logs_a_node_warning_once_and_reports_it():
    monitor = SafetyMonitor(["recorder"])
    assert monitor.heartbeat("recorder", 1.0, "recording stopped: disk full") is True
    assert monitor.heartbeat("recorder", 1.1, "recording stopped: disk full") is False
    assert monitor.warnings == {"recorder": "recording stopped: disk full"}
    monitor.alive("recorder", True)
    assert not monitor.evaluate(1.2).reason.startswith("node recorder")  # a warning never stops the rig
    status = SupervisorStatus(warnings=monitor.warnings)
    assert "warning: recorder: recording stopped: disk full" in status_report(
        load_rig(), status, None, {}, {}
    )
