"""The multi-process stack under test: `cellbot up` with real node processes over Zenoh on
loopback, against a simulated rig run in this process (so the test sees the firmware's
state and the cellbot's true position directly).

The simulated rig plays the roles of the camera (frames published on the bus from this
process) and the board (the firmware emulator served on a pty the link opens). The rig
file says `simulated = false` with the pty as serial port, so `cellbot up` starts only
the host's nodes, exactly as on a real rig.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cellbot.bus.messages import Frame
from cellbot.bus.zenoh_bus import Bus, BusConfig
from cellbot.rig import RigConfig, load_rig
from cellbot.sim import scenario as scenarios
from cellbot.sim.rig import RealTimeRunner, SimulatedRig

STARTUP_TIMEOUT_S = 60.0  # five Python processes importing numpy, zenoh and OpenCV on a loaded 2-core machine
CAMERA = dict(width_px=480, height_px=400, stage_origin_x_px=240.0, stage_origin_y_px=200.0)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def toml_text(table: dict) -> str:
    """A small TOML writer for rig files: top-level scalars, then one level of tables."""

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines = [f"{k} = {value(v)}" for k, v in table.items() if not isinstance(v, dict)]
    for name, section in table.items():
        if isinstance(section, dict):
            lines += ["", f"[{name}]"] + [f"{k} = {value(v)}" for k, v in section.items()]
    return "\n".join(lines) + "\n"


def wait_for(condition, timeout_s: float, what: str, poll_s: float = 0.02):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        result = condition()
        if result:
            return result
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def stop_up(up: subprocess.Popen) -> None:
    """End a `cellbot up` started in its own session: SIGTERM to its group (a clean shutdown), SIGKILL after 20 s."""
    if up.poll() is None:
        os.killpg(up.pid, signal.SIGTERM)
        try:
            up.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGKILL)
            up.wait(10)


def child_pids(parent: int) -> dict[int, str]:
    """pid -> command line of the direct children of `parent` (from /proc)."""
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == parent:
            out[int(entry)] = cmdline
    return out


def log_tail(path: Path) -> str:
    """The end of a `cellbot up` log, for a failure message."""
    return path.read_text()[-4000:]


class Stack:
    """A simulated rig in this process and `cellbot up` in a child process group."""

    def __init__(
        self, tmp_path: Path, *, nodes: list[str], control: dict, seed: int = 3, extra: dict | None = None
    ):
        self.tmp_path = tmp_path
        self.rig_name = f"it{os.getpid()}x{free_port()}"
        self.router = f"tcp/127.0.0.1:{free_port()}"
        scenario = scenarios.load_default()
        scenario = dataclasses.replace(scenario, camera=dataclasses.replace(scenario.camera, **CAMERA))
        self.sim = SimulatedRig.from_scenario(scenario, firmware="python", seed=seed)
        self._frame_pub = None
        self._frames_published = 0
        self.runner = RealTimeRunner(self.sim, frame_period_s=0.1, on_frame=self._publish_frame)
        cam = scenario.camera
        table = {
            "name": self.rig_name,
            "simulated": False,
            "bus": {"router": self.router, "lease_ms": 1000},
            "serial": {"port": self.runner.path},
            "camera": {"source": "sim"},
            "calibration": {
                "um_per_px": cam.um_per_px,
                "flip_y": True,
                "origin_px": [cam.stage_origin_x_px, cam.stage_origin_y_px],
            },
            "control": control,
            "recorder": {"directory": str(tmp_path / "runs"), "flush_ms": 200},
            "supervisor": {"nodes": nodes},
        }
        for section, values in (extra or {}).items():
            table.setdefault(section, {}).update(values)
        self.rig_file = tmp_path / "rig.toml"
        self.rig_file.write_text(toml_text(table))
        self.log_path = tmp_path / "up.log"
        self._log = open(self.log_path, "w")
        self.up = self.bus = None

    def start(self) -> Stack:
        self.up = subprocess.Popen(
            [sys.executable, "-m", "cellbot.cli", "up", "--rig", str(self.rig_file)],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        port = int(self.router.rsplit(":", 1)[1])
        wait_for(lambda: self._listening(port) or self._died(), 30, "the supervisor's router")
        self.bus = Bus(BusConfig(rig=self.rig_name, router=self.router), "test")
        self._frame_pub = self.bus.publisher(Frame)
        self.runner.start()
        return self

    @property
    def driver(self):
        """The emulated firmware (its `state` is what the coils do)."""
        return self.sim.backend

    def field_on(self) -> bool:
        from cellbot import protocol as p

        return self.driver.state == p.State.ACTIVE

    def node_pid(self, name: str) -> int:
        pids = [pid for pid, cmd in child_pids(self.up.pid).items() if f" node {name} " in cmd + " "]
        assert pids, f"no child process for node {name}; log:\n{self.log()}"
        return pids[0]

    def wait(self, condition, timeout_s: float, what: str, poll_s: float = 0.02):
        """wait_for, with the end of the stack's log in the failure message."""
        try:
            return wait_for(condition, timeout_s, what, poll_s)
        except AssertionError as exc:
            raise AssertionError(f"{exc}; `cellbot up` log:\n{self.log()}") from None

    def log(self) -> str:
        """The end of `cellbot up`'s log, and what the simulator in this process did (a stack that never
        sees the cellbot may have had no frames)."""
        self._log.flush()
        state = self.driver.state
        return (
            f"{log_tail(self.log_path)}\n(this process: the simulator rendered "
            f"{self.runner.frames_rendered} frames and published {self._frames_published}; the driver is "
            f"{getattr(state, 'name', state)})"
        )

    def close(self) -> None:
        """Stop `cellbot up` (SIGTERM, then SIGKILL for its whole process group), the bus and the rig."""
        try:
            if self.up is not None:
                if self.up.poll() is None:
                    os.killpg(self.up.pid, signal.SIGTERM)
                    try:
                        self.up.wait(15)
                    except subprocess.TimeoutExpired:
                        pass
                try:
                    os.killpg(self.up.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                self.up.wait(10)
        finally:
            self._log.close()
            try:
                self.runner.close()  # first: its camera thread publishes on the bus
            finally:
                if self.bus is not None:
                    self.bus.close()

    def _publish_frame(self, pixels, t_ns: int) -> None:
        if self._frame_pub is not None:
            self._frame_pub.put(Frame(t_ns=t_ns, seq=0, pixels=pixels))
            self._frames_published += 1

    def _died(self) -> bool:
        if self.up.poll() is not None:
            raise AssertionError(f"`cellbot up` exited with {self.up.returncode}:\n{self.log()}")
        return False

    @staticmethod
    def _listening(port: int) -> bool:
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.fixture
def make_stack(tmp_path):
    stacks = []

    def make(**kwargs) -> Stack:
        stack = Stack(tmp_path, **kwargs)
        stacks.append(stack)
        return stack.start()

    yield make
    for stack in stacks:
        stack.close()


@contextlib.contextmanager
def simulated_rig_up(
    tmp_path: Path, *, firmware: str, camera: dict, physics: dict | None = None, extra: dict | None = None
):
    """`cellbot up` on a simulated rig (the supervisor starts `cellbot sim` and every node) with the
    default scenario's camera and physics replaced in part; yields the rig once its router listens."""
    scenario = scenarios.load_default()
    scenario = dataclasses.replace(
        scenario,
        camera=dataclasses.replace(scenario.camera, **camera),
        physics=dataclasses.replace(scenario.physics, **(physics or {})),
    )
    (tmp_path / "scenario.toml").write_text(scenario.to_toml())
    router = f"tcp/127.0.0.1:{free_port()}"
    table = {
        "name": f"sil{os.getpid()}x{free_port()}",
        "simulated": True,
        "bus": {"router": router},
        "calibration": {
            "um_per_px": scenario.camera.um_per_px,
            "origin_px": [scenario.camera.stage_origin_x_px, scenario.camera.stage_origin_y_px],
        },
        "sim": {"scenario": str(tmp_path / "scenario.toml"), "firmware": firmware},
        "recorder": {"directory": str(tmp_path / "runs")},
    }
    for section, values in (extra or {}).items():
        table.setdefault(section, {}).update(values)
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(toml_text(table))
    log = open(tmp_path / "up.log", "w")
    up = subprocess.Popen(
        [sys.executable, "-m", "cellbot.cli", "up", "--rig", str(rig_file)],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        port = int(router.rsplit(":", 1)[1])  # the router first: a client gives up after a few seconds
        wait_for(lambda: Stack._listening(port) or up.poll() is not None, STARTUP_TIMEOUT_S, "the router")
        rig: RigConfig = load_rig(rig_file)
        yield rig
    except AssertionError as exc:  # the stack's side of a failure: the end of its log
        log.flush()
        raise AssertionError(f"{exc}; `cellbot up` log:\n{log_tail(tmp_path / 'up.log')}") from None
    finally:
        stop_up(up)
        log.close()
