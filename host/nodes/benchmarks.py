"""Latency of the node chain across real processes (collected by `cellbot bench`).

- bench_command_to_serial: FieldRequest published here -> link node process ->
  SET_ROLLING bytes on the serial port (a pty whose far end is a stand-in driver in
  this process that answers at once, so the figure is the host's share only).
- bench_frame_to_state: Frame published here -> vision process -> estimator process
  -> RobotState back here.
- bench_frame_to_serial: the whole chain in one piece, Frame published here ->
  vision -> estimator -> controller (closed-loop MPC with a model learned from the
  lab recording) -> link -> SET_ROLLING bytes on the pty, with its parts; once with
  full frames, once with the tracking windows a camera with [camera] track_window_px sends.
This process is the bus router, so it sees every topic; all times are on one
clock (CLOCK_MONOTONIC, shared by the processes).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import tty
from pathlib import Path

import numpy as np

from cellbot import protocol as p

from ..bus.messages import FieldRequest, Frame, NodeHeartbeat, RobotState
from ..bus.zenoh_bus import Bus
from ..rig import load_rig

STARTUP_TIMEOUT_S = 60.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _figures(latencies_s: list[float], sent: int) -> dict:
    us = np.array(latencies_s) * 1e6
    return {
        "samples": len(us),
        "lost": sent - len(us),
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
    }


class _StandInDriver:
    """Answers HELLO with INFO and everything else with ACK; timestamps each SET_ROLLING by heading
    (`arrivals`, the first of each heading) and in order (`rolling`: arrival time, heading)."""

    def __init__(self):
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        self._slave = slave
        self.arrivals: dict[float, float] = {}
        self.rolling: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        decoder, seq = p.StreamDecoder(), 0
        info = p.Info(
            protocol_version=p.PROTOCOL_VERSION,
            firmware_major=0,
            firmware_minor=0,
            firmware_patch=0,
            definitions_hash=p.DEFINITIONS_HASH,
            rig_id=0,
            capabilities=1,
            coil_count=6,
            f_max_hz=20.0,
            amplitude_max=1.0,
            watchdog_timeout_ms=500,
            telemetry_period_ms=100,
            synthesis_rate_hz=10000,
        )
        while not self._stop.is_set():
            try:
                data = os.read(self.master, 4096)
            except OSError:
                return
            now = time.monotonic()
            for item in decoder.feed(data):
                if not isinstance(item, p.Packet):
                    continue
                msg = item.message
                if isinstance(msg, p.SetRolling):
                    self.arrivals.setdefault(round(msg.heading_rad, 4), now)
                    self.rolling.append((now, msg.heading_rad))
                reply = info if isinstance(msg, p.Hello) else p.Ack(ack_seq=item.seq, ack_msg_id=msg.DEF.id)
                os.write(self.master, p.encode(reply, seq))
                seq = (seq + 1) & 0xFFFF

    def close(self) -> None:
        self._stop.set()
        for fd in (self.master, self._slave):
            os.close(fd)


class _Rig:
    """A temporary rig file with a free router port, and node processes started from it."""

    def __init__(self, folder: Path, serial_port: str = "", more_toml: str = ""):
        port = _free_port()
        self.file = folder / "rig.toml"
        self.file.write_text(
            f'name = "bench{port}"\n[bus]\nrouter = "tcp/127.0.0.1:{port}"\n'
            f'[serial]\nport = "{serial_port}"\n[safety]\ncommand_stale_ms = 1000\n'
            "[calibration]\num_per_px = 1.0\n" + more_toml
        )
        self.rig = load_rig(self.file)
        self.children: list[subprocess.Popen] = []

    def start(self, bus: Bus, *nodes: str) -> None:
        beats = {n: bus.subscribe(NodeHeartbeat, suffix=n) for n in nodes}
        for node in nodes:
            self.children.append(
                subprocess.Popen(
                    [sys.executable, "-m", "cellbot.cli", "node", node, "--rig", str(self.file)],
                    stdout=subprocess.DEVNULL,
                )
            )
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        for node, inbox in beats.items():
            while inbox.get(0.2) is None:
                if time.monotonic() > deadline or any(c.poll() is not None for c in self.children):
                    raise RuntimeError(f"node {node} did not start")

    def close(self) -> None:
        for child in self.children:
            child.terminate()
        for child in self.children:
            try:
                child.wait(10)
            except subprocess.TimeoutExpired:
                child.kill()


def bench_command_to_serial(quick: bool) -> dict:
    n = 50 if quick else 300
    with tempfile.TemporaryDirectory() as folder:
        driver = _StandInDriver()
        rig = _Rig(Path(folder), driver.path)
        try:
            with Bus(rig.rig.bus, "bench", as_router=True) as bus:
                rig.start(bus, "link")
                pub = bus.publisher(FieldRequest)
                latencies, sent_at = [], {}
                time.sleep(0.5)  # the handshake
                for i in range(n):
                    heading = round(0.001 * (i + 1), 4)
                    sent_at[heading] = time.monotonic()
                    pub.put(
                        FieldRequest(frequency_hz=1.0, heading_rad=heading, amplitude=0.5, source="bench")
                    )
                    time.sleep(0.02)
                time.sleep(0.5)
                latencies = [driver.arrivals[h] - t for h, t in sent_at.items() if h in driver.arrivals]
        finally:
            rig.close()
            driver.close()
    return _figures(latencies, n)


def bench_frame_to_state(quick: bool) -> dict:
    from ..vision.synthetic import microscope_frame

    n = 30 if quick else 200
    arrivals: dict[int, int] = {}  # frame t_ns (carried by Detection and RobotState) -> RobotState arrival
    with tempfile.TemporaryDirectory() as folder:
        rig = _Rig(Path(folder))
        try:
            with Bus(rig.rig.bus, "bench", as_router=True) as bus:
                bus.subscribe(RobotState, callback=lambda m: arrivals.setdefault(m.t_ns, time.monotonic_ns()))
                rig.start(bus, "vision", "estimator")
                pub = bus.publisher(Frame)
                frames = [microscope_frame((480, 640), (320 + 0.5 * i, 240.0)) for i in range(n)]
                sent_ns = []
                for pixels in frames:
                    sent_ns.append(time.monotonic_ns())
                    pub.put(Frame(t_ns=sent_ns[-1], seq=0, pixels=pixels))
                    time.sleep(0.1)  # the camera's 10 fps
                time.sleep(0.5)
        finally:
            rig.close()
    if not arrivals:
        raise RuntimeError("no RobotState came back from the vision and estimator processes")
    return _figures([(arrivals[t] - t) * 1e-9 for t in sent_ns if t in arrivals], n)


def _model_file(path: Path, rig_name: str) -> Path:
    """A closed-loop model for the controller node, learned from the lab's recording (px taken as um)."""
    from ..learning.benchmarks import LAB_FILE
    from ..learning.legacy import import_legacy
    from ..learning.model import CellbotModel

    CellbotModel.fit(import_legacy(LAB_FILE, um_per_px=1.0, rig=rig_name)).save(path)
    return path


def _percentiles(values_s: list[float], prefix: str) -> dict:
    us = np.array(values_s) * 1e6
    return {f"{prefix}median_us": float(np.median(us)), f"{prefix}p99_us": float(np.percentile(us, 99))}


def bench_frame_to_serial(quick: bool) -> dict:
    """Lab frame published -> vision -> estimator -> controller -> link -> SET_ROLLING on the pty,
    with full frames (top level) and, under `window`, as a camera with [camera] track_window_px
    sends them: a window around the cellbot where the newest Detection puts it, a full frame every
    `full_frame_every` (split into `window/windows/...` and `window/full/...`).

    A frame's latency ends when the bytes of the first command stamped after its RobotState reached
    the router arrive on the pty. The controller steps on its own clock (control.dt_s), so the total
    includes the wait for its next tick; frames come at seeded random intervals of 1..2 periods so
    that the wait is sampled over the whole period. `processing` is the chain without that wait and
    without the MPC step (frame -> state plus command -> bytes). A state that reaches the router just
    before a tick but the controller just after it (a window of one bus hop and one step, under 1 %
    of a period) is counted with that tick's command, one period too short.
    """
    from ..rig import CameraSettings, VisionSettings
    from ..vision.benchmarks import LAB_FRAME
    from ..vision.tracking_window import TrackingWindow

    n = 30 if quick else 200
    camera = CameraSettings(track_window_px=2 * VisionSettings().roi_px)
    full = _frame_chain(n, None)
    window = _frame_chain(n, TrackingWindow.from_settings(camera, VisionSettings()))
    return {
        "frame_px": f"{LAB_FRAME[1]} x {LAB_FRAME[0]}",
        **full,
        "window": {
            "window_px": camera.track_window_px,
            "full_frame_every": camera.full_frame_every,
            **window,
        },
        "window_over_full_frame_to_state_median": window["frame_to_state_median_us"]
        / full["frame_to_state_median_us"],
    }


def _frame_chain(n: int, window) -> dict:
    """Run the chain on n frames (after 5 that acquire the cellbot), cut by `window` when given."""
    from ..bus.messages import Detection, ReferencePoint
    from ..vision.benchmarks import LAB_FRAME
    from ..vision.synthetic import microscope_frame

    states: dict[int, int] = {}  # frame t_ns -> RobotState arrival (ns)
    commands: list[FieldRequest] = []
    with tempfile.TemporaryDirectory() as folder:
        model = Path(folder) / "model.npz"
        driver = _StandInDriver()
        rig = _Rig(Path(folder), driver.path, f'[control]\nmodel = "{model}"\n')
        period_s = rig.rig.control.dt_s
        try:
            _model_file(model, rig.rig.name)
            with Bus(rig.rig.bus, "bench", as_router=True) as bus:
                bus.subscribe(RobotState, callback=lambda m: states.setdefault(m.t_ns, time.monotonic_ns()))
                bus.subscribe(FieldRequest, callback=lambda m: None if m.is_field_off else commands.append(m))
                detections = bus.subscribe(Detection, newest_only=True)
                rig.start(bus, "vision", "estimator", "controller", "link")
                frames, reference = bus.publisher(Frame), bus.publisher(ReferencePoint)
                base = microscope_frame(LAB_FRAME, (1000.0, 1024.0))
                rng = np.random.default_rng(0)
                sent_ns, whole = [], []
                for i in range(n + 5):  # the first 5 acquire the cellbot and start the estimator
                    pixels, roi_x, roi_y = np.roll(base, i, axis=1), 0, 0  # 1 px per frame across the bearing
                    if i == 5:
                        reference.put(ReferencePoint(x_um=1000.0, y_um=-824.0))  # 200 um above the start
                        time.sleep(2 * period_s)
                    sent_ns.append(time.monotonic_ns())
                    if window is not None:  # what the camera node does with each captured frame
                        detection = detections.get(0)
                        if detection is not None:
                            window.observe(detection.found, detection.x_px, detection.y_px)
                        pixels, roi_x, roi_y = window.cut(pixels)
                    whole.append(pixels.shape == base.shape)
                    frames.put(Frame(t_ns=sent_ns[-1], seq=0, pixels=pixels, roi_x=roi_x, roi_y=roi_y))
                    time.sleep(period_s * (1.0 + rng.random()))
                time.sleep(0.5)
        finally:
            rig.close()
            driver.close()
    sent_ns, whole = sent_ns[5:], whole[5:]
    figures = _chain_figures(sent_ns, states, commands, driver.rolling, period_s)
    if window is None:
        return figures
    parts = {
        "windows": [t for t, w in zip(sent_ns, whole) if not w],
        "full": [t for t, w in zip(sent_ns, whole) if w],
    }
    return {
        **figures,
        **{
            name: _chain_figures(part, states, commands, driver.rolling, period_s)
            for name, part in parts.items()
            if part
        },
    }


def _chain_figures(
    sent_ns: list[int],
    states: dict[int, int],
    commands: list[FieldRequest],
    rolling: list[tuple[float, float]],
    period_s: float,
) -> dict:
    """Match each frame to the first command after its state, and that command to its bytes."""
    commands = sorted(commands, key=lambda c: c.t_ns)
    stamps = np.array([c.t_ns for c in commands])
    serial_ns = np.array([t * 1e9 for t, _ in rolling])
    serial_heading = np.array([h for _, h in rolling])
    state_ns = np.sort(list(states.values()))
    totals, to_state, waits, to_serial, lost = [], [], [], [], {"no_state": 0, "no_command": 0, "no_bytes": 0}
    for sent in sent_ns:
        if sent not in states:
            lost["no_state"] += 1
            continue
        arrived = states[sent]
        k = int(np.searchsorted(stamps, arrived, side="right"))
        newer = state_ns[state_ns > arrived]
        if k == len(commands) or (len(newer) and newer[0] < stamps[k]):  # none, or it used a newer state
            lost["no_command"] += 1
            continue
        match = (serial_ns >= stamps[k]) & (np.abs(serial_heading - commands[k].heading_rad) < 1e-5)
        if not match.any():
            lost["no_bytes"] += 1
            continue
        serial = float(serial_ns[match].min())
        totals.append((serial - sent) * 1e-9)
        to_state.append((arrived - sent) * 1e-9)
        waits.append((stamps[k] - arrived) * 1e-9)
        to_serial.append((serial - stamps[k]) * 1e-9)
    if not totals:
        raise RuntimeError(f"no frame reached the serial port as a command ({lost})")
    processing = np.array(to_state) + np.array(to_serial)
    return {
        "frames": len(sent_ns),
        "samples": len(totals),
        **{f"lost_{k}": v for k, v in lost.items()},
        "control_period_s": period_s,
        **_percentiles(totals, ""),
        "max_us": float(np.max(totals) * 1e6),
        **_percentiles(list(processing), "processing_"),
        **_percentiles(to_state, "frame_to_state_"),
        **_percentiles(waits, "state_to_command_"),
        **_percentiles(to_serial, "command_to_serial_"),
    }
