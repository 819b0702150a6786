"""Latency of the node chain across real processes (collected by `cellbot bench`).

- bench_command_to_serial: FieldRequest published here -> link node process ->
  SET_ROLLING bytes on the serial port (a pty whose far end is a stand-in driver in
  this process that answers at once, so the figure is the host's share only).
- bench_frame_to_state: Frame published here -> vision process -> estimator process
  -> RobotState back here.
- bench_frame_to_serial: the whole chain in one piece at full lab resolution, as the
  lab runs it: a camera process (vision and estimator inline) captures a frame ->
  controller (closed-loop MPC with a model learned from the lab recording) -> link
  -> SET_ROLLING bytes on the pty, with its parts; at 10 and 75 fps, quiet and with
  two busy processes beside it; and, for comparison, the path with full frames
  published to a vision process.
- bench_link_heartbeat: the gaps between the link's frames to a driver whose
  watchdog is short, quiet and with two busy processes beside it.
- bench_bus_hop: one hop of a small message from a publisher process to this one,
  through cellbot's Bus and as raw zenoh bytes, at the control rate (both processes
  idle between messages) and at 1 kHz (kept awake): what each of the chain's hops costs.
This process is the bus router, so it sees every topic; all times are on one
clock (CLOCK_MONOTONIC, shared by the processes). Like the supervisor, it runs at
the real-time priority it gives the nodes on the control path (where the OS allows;
the figures say what was granted), and the busy processes run at normal priority.
"""

from __future__ import annotations

import contextlib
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
from ..supervised_process import PRIORITY_ENV, drop_priority
from .realtime import request_priority

STARTUP_TIMEOUT_S = 60.0
# A busy process at normal priority that dies with this one (PR_SET_PDEATHSIG, where there is prctl).
BUSY = (
    "import ctypes, os, signal\n"
    "os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))\n"
    "os.setpriority(os.PRIO_PROCESS, 0, 0)\n"
    "try:\n    ctypes.CDLL(None).prctl(1, signal.SIGKILL)\nexcept AttributeError:\n    pass\n"
    "while True:\n    pass\n"
)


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

    def __init__(self, watchdog_ms: int = 500):
        self.watchdog_ms = watchdog_ms
        self.frames: list[float] = []  # arrival time of every host frame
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
            watchdog_timeout_ms=self.watchdog_ms,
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
                self.frames.append(now)
                if isinstance(msg, p.SetRolling):
                    self.arrivals.setdefault(round(msg.heading_rad, 4), now)
                    self.rolling.append((now, msg.heading_rad))
                reply = info if isinstance(msg, p.Hello) else p.Ack(ack_seq=item.seq, ack_msg_id=msg.DEF.id)
                try:
                    os.write(self.master, p.encode(reply, seq))
                except OSError:
                    return  # closed
                seq = (seq + 1) & 0xFFFF

    def close(self) -> None:
        self._stop.set()
        for fd in (self.master, self._slave):
            os.close(fd)


class _Rig:
    """A temporary rig file with a free router port, and node processes started from it."""

    def __init__(self, folder: Path, serial_port: str = "", more_toml: str = "", name: str = ""):
        port = _free_port()
        self.file = folder / "rig.toml"
        self.file.write_text(
            f'name = "{name or f"bench{port}"}"\n[bus]\nrouter = "tcp/127.0.0.1:{port}"\n'
            f'[serial]\nport = "{serial_port}"\n[safety]\ncommand_stale_ms = 1000\n'
            "[calibration]\num_per_px = 1.0\n" + more_toml
        )
        self.rig = load_rig(self.file)
        self.children: list[subprocess.Popen] = []

    def start(self, bus: Bus, *nodes: str) -> dict[str, str]:
        """Start the nodes (the real-time ones asked for their priority, as the supervisor does);
        what priority each got."""
        beats = {n: bus.subscribe(NodeHeartbeat, suffix=n) for n in nodes}
        for node in nodes:
            priority = self.rig.supervisor.priority_of(node)
            self.children.append(
                subprocess.Popen(
                    [sys.executable, "-m", "cellbot.cli", "node", node, "--rig", str(self.file)],
                    stdout=subprocess.DEVNULL,
                    env=None if priority is None else {**os.environ, PRIORITY_ENV: str(priority)},
                )
            )
        granted = {}
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        for node, inbox in beats.items():
            while (beat := inbox.get(0.2)) is None:
                if time.monotonic() > deadline or any(c.poll() is not None for c in self.children):
                    raise RuntimeError(f"node {node} did not start")
            granted[node] = beat.priority or "normal (not asked)"
        return granted

    def close(self) -> None:
        for child in self.children:
            child.terminate()
        for child in self.children:
            try:
                child.wait(10)
            except subprocess.TimeoutExpired:
                child.kill()


@contextlib.contextmanager
def busy_processes(n: int):
    """`n` processes that only spin, at normal priority, for as long as the block runs."""
    procs = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(n)]
    try:
        yield
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()


@contextlib.contextmanager
def router_priority(rig):
    """This process (the router) at the nodes' real-time priority, as `cellbot up` runs the supervisor."""
    granted = request_priority(rig.supervisor.realtime_priority)
    try:
        yield granted
    finally:
        drop_priority()


def bench_link_heartbeat(quick: bool) -> dict:
    """Gaps between the link's frames (heartbeats while it holds a command) to a driver with a 60 ms
    watchdog, so a heartbeat every 20 ms, while commands arrive at 10 Hz; quiet and with two busy
    processes. The limit is watchdog / 3 + 10 ms at the 99.9th percentile."""
    seconds = 4.0 if quick else 30.0
    watchdog_ms = 60
    out: dict = {"watchdog_ms": watchdog_ms, "limit_ms": watchdog_ms / 3 + 10.0}
    for load, busy in (("quiet", 0), ("busy", 2)):
        with tempfile.TemporaryDirectory() as folder:
            driver = _StandInDriver(watchdog_ms)
            rig = _Rig(Path(folder), driver.path)
            try:
                with Bus(rig.rig.bus, "bench", as_router=True) as bus:
                    priority = rig.start(bus, "link")["link"]
                    pub = bus.publisher(FieldRequest)
                    with router_priority(rig.rig) as router, busy_processes(busy):
                        time.sleep(0.5)  # the handshake, and the busy processes under way
                        start = len(driver.frames)
                        end = time.monotonic() + seconds
                        while time.monotonic() < end:
                            pub.put(
                                FieldRequest(frequency_hz=1.0, heading_rad=0.5, amplitude=0.5, source="bench")
                            )
                            time.sleep(0.1)
                        arrivals = driver.frames[start:]
            finally:
                rig.close()
                driver.close()
        gaps_ms = np.diff(arrivals) * 1e3
        out[load] = {
            "busy_processes": busy,
            "link_priority": priority,
            "router_priority": router,
            "gaps": len(gaps_ms),
            "gap_p50_ms": float(np.percentile(gaps_ms, 50)),
            "gap_p99_ms": float(np.percentile(gaps_ms, 99)),
            "gap_p999_ms": float(np.percentile(gaps_ms, 99.9)),
            "gap_max_ms": float(gaps_ms.max()),
            "over_limit": int((gaps_ms > out["limit_ms"]).sum()),
        }
    return out


HOP_PUBLISHER = (  # argv: router endpoint, raw (1) or a RobotState (0), period (s), messages
    "import sys, time\n"
    "from cellbot.bus.config import BusConfig\n"
    "from cellbot.bus.messages import RobotState\n"
    "from cellbot.bus.zenoh_bus import Bus\n"
    "router, raw, period, n = sys.argv[1], sys.argv[2] == '1', float(sys.argv[3]), int(sys.argv[4])\n"
    "with Bus(BusConfig(rig='bench', router=router), 'hop') as bus:\n"
    "    pub = None if raw else bus.publisher(RobotState)\n"
    "    time.sleep(1.0)  # the router learns the subscription\n"
    "    for i in range(n):\n"
    "        if pub is None:\n"
    "            bus.put_raw(bus.key('hop'), time.monotonic_ns().to_bytes(8, 'little') + bytes(80))\n"
    "        else:\n"
    "            pub.put(RobotState(t_ns=time.monotonic_ns(), x_um=1.0, y_um=2.0, valid=True))\n"
    "        time.sleep(period)\n"
)


def bench_bus_hop(quick: bool) -> dict:
    """A small message from a publisher process to this one (the router, as the supervisor is), its
    publish time to its callback here: a RobotState through the Bus (JSON, decoded) and 88 raw bytes,
    at the control rate (10 Hz: both processes idle between messages) and at 1 kHz (kept awake)."""
    n = 30 if quick else 300
    out: dict = {"messages": n}
    for name, raw, period_s in (
        ("bus_10hz", False, 0.1),
        ("raw_10hz", True, 0.1),
        ("bus_1khz", False, 0.001),
    ):
        out.update(_percentiles(_hop(raw, period_s, n)[10:], f"{name}_"))
    out["bus_10hz_over_1khz_median"] = out["bus_10hz_median_us"] / out["bus_1khz_median_us"]
    out["bus_over_raw_10hz_median"] = out["bus_10hz_median_us"] / out["raw_10hz_median_us"]
    return out


def _hop(raw: bool, period_s: float, n: int) -> list[float]:
    from ..bus.config import BusConfig

    config = BusConfig(rig="bench", router=f"tcp/127.0.0.1:{_free_port()}")
    latencies: list[float] = []
    with Bus(config, "bench", as_router=True) as bus:
        if raw:
            bus.subscribe_raw(
                bus.key("hop"),
                lambda _, payload: latencies.append(
                    (time.monotonic_ns() - int.from_bytes(payload[:8], "little")) * 1e-9
                ),
            )
        else:
            bus.subscribe(
                RobotState, callback=lambda m: latencies.append((time.monotonic_ns() - m.t_ns) * 1e-9)
            )
        subprocess.run(
            [sys.executable, "-c", HOP_PUBLISHER, config.router, str(int(raw)), str(period_s), str(n)],
            check=True,
            timeout=STARTUP_TIMEOUT_S + n * period_s,
        )
        time.sleep(0.2)
    if len(latencies) < n // 2:
        raise RuntimeError(f"only {len(latencies)} of {n} messages arrived")
    return latencies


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


FPS = (10, 75)
CHAIN_RIG = "benchchain"  # the rig name the chain's model is learned for


def bench_frame_to_serial(quick: bool) -> dict:
    """Capture -> SET_ROLLING bytes on the pty at full lab resolution, as the lab runs it (vision and the
    estimator in the camera process, `fps<N>_<quiet|busy>`), and the path with full frames published to
    a vision process (`vision_node`, quiet, 10 fps) for comparison.

    The camera replays BMP images (a file source) at the frame rate; a frame's time is its capture
    time, stamped by the camera node after the read. A frame's latency ends when the bytes of the first
    command stamped after its RobotState reached the router arrive on the pty; a frame whose state was
    superseded before the controller's next period (at 75 fps most of them: one command per control
    period) drives no command and is counted under lost_no_command. The last half second of each run
    is left out (its last frames have no successor to supersede them).
    """
    from ..vision.benchmarks import LAB_FRAME

    seconds = 3.0 if quick else 20.0
    out: dict = {"frame_px": f"{LAB_FRAME[1]} x {LAB_FRAME[0]}"}
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        model = _model_file(folder / "model.npz", CHAIN_RIG)
        images = _lab_images(folder / "images")
        for fps in FPS:
            for load, busy in (("quiet", 0), ("busy", 2)):
                out[f"fps{fps}_{load}"] = _inline_chain(folder, model, images, fps, seconds, busy)
        out["vision_node"] = _vision_node_chain(30 if quick else 200)
    return out


def _lab_images(folder: Path) -> list[Path]:
    """Full lab frames with the cellbot 2 px further right in each, as BMP (the quickest to read back)."""
    import cv2

    from ..vision.benchmarks import LAB_FRAME
    from ..vision.synthetic import microscope_frame

    folder.mkdir()
    images = []
    for k in range(24):
        images.append(folder / f"at{k:02d}.bmp")
        cv2.imwrite(str(images[-1]), microscope_frame(LAB_FRAME, (1000.0 + 2 * k, 1024.0), seed=1))
    return images


def _inline_chain(folder: Path, model: Path, images: list[Path], fps: int, seconds: float, busy: int) -> dict:
    """One run: the camera replays `images` back and forth at `fps` for `seconds` (after one second that
    acquires the cellbot and starts the estimator), beside `busy` busy processes."""
    from ..bus.messages import Detection, ReferencePoint

    run = folder / f"fps{fps}_busy{busy}"
    run.mkdir()
    cycle = images + images[-2:0:-1]
    warmup = fps
    for i in range(warmup + int(seconds * fps)):
        (run / f"f{i:06d}.bmp").symlink_to(cycle[i % len(cycle)])
    states: dict[int, int] = {}
    captured: list[int] = []
    commands: list[FieldRequest] = []
    driver = _StandInDriver()
    rig = _Rig(
        run,
        driver.path,
        f'[control]\nmodel = "{model}"\n[camera]\nsource = "file:{run}/f*.bmp"\nfps = {fps}\n',
        CHAIN_RIG,
    )
    try:
        with Bus(rig.rig.bus, "bench", as_router=True) as bus:
            bus.subscribe(RobotState, callback=lambda m: states.setdefault(m.t_ns, time.monotonic_ns()))
            bus.subscribe(Detection, callback=lambda m: captured.append(m.t_ns))
            bus.subscribe(FieldRequest, callback=lambda m: None if m.is_field_off else commands.append(m))
            granted = rig.start(bus, "controller", "link")
            reference = bus.publisher(ReferencePoint)
            reference.put(ReferencePoint(x_um=1000.0, y_um=-824.0))  # 200 um above the start
            with router_priority(rig.rig) as router, busy_processes(busy):
                granted |= rig.start(bus, "camera")
                camera = rig.children[-1]
                while camera.poll() is None:  # it stops at the end of the images
                    reference.put(ReferencePoint(x_um=1000.0, y_um=-824.0))
                    time.sleep(0.2)
                time.sleep(0.5)
    finally:
        rig.close()
        driver.close()
    captured = sorted(captured)[warmup : -max(1, fps // 2)]  # the last frames have no successor: their
    # state is never superseded, so the next period's command would count as theirs
    figures = _chain_figures(captured, states, commands, driver.rolling, rig.rig.control.dt_s)
    return {"fps": fps, "busy_processes": busy, "priority": {"router": router, **granted}, **figures}


def _vision_node_chain(n: int) -> dict:
    """The path without inline vision: n full frames (after 5 that acquire the cellbot) published
    here to a vision process, at seeded random intervals of 1..2 control periods."""
    from ..bus.messages import ReferencePoint
    from ..vision.benchmarks import LAB_FRAME
    from ..vision.synthetic import microscope_frame

    states: dict[int, int] = {}  # frame t_ns -> RobotState arrival (ns)
    commands: list[FieldRequest] = []
    with tempfile.TemporaryDirectory() as folder:
        model = Path(folder) / "model.npz"
        driver = _StandInDriver()
        rig = _Rig(
            Path(folder), driver.path, f'[control]\nmodel = "{model}"\n[camera]\ninline_vision = false\n'
        )
        period_s = rig.rig.control.dt_s
        try:
            _model_file(model, rig.rig.name)
            with Bus(rig.rig.bus, "bench", as_router=True) as bus:
                bus.subscribe(RobotState, callback=lambda m: states.setdefault(m.t_ns, time.monotonic_ns()))
                bus.subscribe(FieldRequest, callback=lambda m: None if m.is_field_off else commands.append(m))
                rig.start(bus, "vision", "estimator", "controller", "link")
                frames, reference = bus.publisher(Frame), bus.publisher(ReferencePoint)
                base = microscope_frame(LAB_FRAME, (1000.0, 1024.0))
                rng = np.random.default_rng(0)
                sent_ns = []
                for i in range(n + 5):  # the first 5 acquire the cellbot and start the estimator
                    pixels = np.roll(base, i, axis=1)  # 1 px per frame across the bearing
                    if i == 5:
                        reference.put(ReferencePoint(x_um=1000.0, y_um=-824.0))  # 200 um above the start
                        time.sleep(2 * period_s)
                    sent_ns.append(time.monotonic_ns())
                    frames.put(Frame(t_ns=sent_ns[-1], seq=0, pixels=pixels))
                    time.sleep(period_s * (1.0 + rng.random()))
                time.sleep(0.5)
        finally:
            rig.close()
            driver.close()
    return _chain_figures(sent_ns[5:], states, commands, driver.rolling, period_s)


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
        **_percentiles(totals, "total_"),
        "total_max_us": float(np.max(totals) * 1e6),
        **_percentiles(list(processing), "processing_"),
        **_percentiles(to_state, "frame_to_state_"),
        **_percentiles(waits, "state_to_command_"),
        **_percentiles(to_serial, "command_to_serial_"),
    }
