"""The recorder's MCAP log: round trip, a torn file still reads, SIGKILL loses < 1 s, replay."""

import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from cellbot.bus.messages import Frame, NodeHeartbeat, RobotState
from cellbot.bus.zenoh_bus import Bus, BusConfig
from cellbot.nodes.recorder import LogError, LogWriter, log_rig_file, message_type_for, read_log
from cellbot.nodes.replay import replay


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_sample_log(path, n=50):
    log = LogWriter(path, rig_name="r", rig_file_text="name = 'r'\n")
    for i in range(n):
        log.write("cellbot/r/state", RobotState(t_ns=i, seq=i, x_um=float(i), valid=True).encode(), 1000 + i)
    log.write("cellbot/r/camera/frame", Frame(5, 1, np.arange(6, dtype=np.uint8).reshape(2, 3)).encode(), 2000)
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
    counts = replay(tmp_path / "a.mcap", lambda k, d: sent.append((k, d)), rig="new", sleep=sleeps.append,
                    clock=lambda: 0.0)  # fmt: skip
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
    rig.write_text(f'name = "rec{port}"\n[bus]\nrouter = "tcp/127.0.0.1:{port}"\n'
                   f'[recorder]\ndirectory = "{tmp_path / "runs"}"\nflush_ms = 200\n')  # fmt: skip
    config = BusConfig(rig=f"rec{port}", router=f"tcp/127.0.0.1:{port}")
    with Bus(config, "test", as_router=True) as bus:
        beats = bus.subscribe(NodeHeartbeat, suffix="recorder")
        proc = subprocess.Popen([sys.executable, "-m", "cellbot.cli", "node", "recorder", "--rig", str(rig)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
        try:
            deadline = time.monotonic() + 60
            while beats.get(0.2) is None:
                assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read().decode()[-2000:]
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
        print(f"\nrecorder SIGKILL: {len(states)} of 150 states kept, the newest sent {1000 * lost_s:.0f} ms before the kill")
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
