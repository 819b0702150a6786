"""What `cellbot up` checks before it starts any node: everything the rig file names.

The loader has already refused bad settings (every one at once). This checks the
world they point at, so that a lab's first `cellbot up` fails in one go, with one
line per problem naming the key and the fix, instead of node by node: the serial
port is there, the bus endpoints are well formed and free, the camera source can
be reached, the folders the recorder and dashboard write to are writable, and a
model file or command script can drive this rig. A model file not written yet is
no problem (the controller idles until `learn fit`).
"""

from __future__ import annotations

import os
import re
import socket
from pathlib import Path

from .rig import RigConfig

ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/(\[[0-9a-fA-F:]+\]|[^:/\s]+):(\d+)$")


def rig_problems(rig: RigConfig, nodes: list[str], *, sim_camera: bool = False) -> list[str]:
    """Every problem that would stop the rig from running, one line each (empty: go)."""
    from .nodes import NODES

    src = rig.source or "rig file"
    problems = []
    unknown = [n for n in nodes if n not in NODES]
    if unknown:
        problems.append(
            f"{src}: supervisor.nodes names unknown node(s) {', '.join(unknown)}; "
            f"known: {', '.join(sorted(NODES))}"
        )
    if sim_camera and rig.simulated:
        problems.append(
            f"{src}: --sim-camera drives a real coil driver, but the rig file says simulated = true; "
            "omit --sim-camera (the simulated rig simulates the driver too) or set simulated = false"
        )
    if "link" in nodes and not rig.simulated:
        problems += _serial_problems(rig, src)
    problems += _bus_problems(rig, src, nodes)
    if "camera" in nodes:
        from .nodes.camera import source_problem

        problem = source_problem(rig.camera)
        if problem:
            problems.append(f"{src}: camera.source: {problem}")
    if "recorder" in nodes:
        problems += _writable(rig.recorder.directory, f"{src}: recorder.directory")
    if "dashboard" in nodes:
        problems += _writable(rig.dashboard.directory, f"{src}: dashboard.directory")
    if "controller" in nodes:
        problems += _control_problems(rig, src)
    return problems


def _serial_problems(rig: RigConfig, src: str) -> list[str]:
    port = os.environ.get("CELLBOT_SERIAL_PORT") or rig.serial.port
    if not port:
        return [f"{src}: serial.port is empty; set the coil driver's port (e.g. /dev/ttyACM0)"]
    if "://" not in port and not Path(port).exists():
        return [
            f"{src}: serial.port {port}: no such device; plug the board in and give its port "
            "(ls /dev/ttyACM* /dev/ttyUSB*)"
        ]
    return []


def _bus_problems(rig: RigConfig, src: str, nodes: list[str]) -> list[str]:
    match = ENDPOINT.match(rig.bus.router)
    if not match:
        return [
            f"{src}: bus.router {rig.bus.router!r} is not an endpoint like tcp/127.0.0.1:7447; fix [bus] router"
        ]
    problems = []
    for key, path in (
        ("access_control_file", rig.bus.access_control_file),
        ("credentials_file", rig.bus.credentials_file),
    ):
        if path and not Path(path).is_file():
            problems.append(f"{src}: bus.{key} {path}: no such file; fix the path (docs/safety.md)")
    kind, host, port = match.groups()
    if kind == "tcp" and _in_use(host.strip("[]"), int(port)):
        problems.append(
            f"{src}: bus.router {rig.bus.router}: the port is in use (another `cellbot up`?); stop it "
            "or choose another port"
        )
    if "dashboard" in nodes and rig.dashboard.port and _in_use(rig.dashboard.bind, rig.dashboard.port):
        problems.append(
            f"{src}: dashboard.port {rig.dashboard.port} on {rig.dashboard.bind} is in use; stop what "
            "serves it or choose another port"
        )
    return problems


def _in_use(host: str, port: int) -> bool:
    """True when nothing can listen on host:port now (a local address only; others are not ours to test)."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror:
        return False
    family, _, _, _, address = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(address)
        except OSError as exc:
            return exc.errno == 98  # EADDRINUSE; not-local addresses are the router's to report
    return False


def _writable(directory: str, where: str) -> list[str]:
    path = Path(directory).absolute()
    existing = next(p for p in (path, *path.parents) if p.exists())
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        return [
            f"{where} {directory}: cannot write there ({existing} is not a writable folder); give a folder "
            "you can write to"
        ]
    return []


def _control_problems(rig: RigConfig, src: str) -> list[str]:
    cfg = rig.control
    if cfg.script:
        from .control.script import script_for

        try:
            script_for(cfg)
        except ValueError as exc:
            return [f"{src}: control.script: {exc}"]
        return []
    if cfg.model and Path(cfg.model).exists():
        from .nodes.controller import model_problem_for

        problem = model_problem_for(rig, cfg.model)
        if problem:
            return [
                f"{src}: control.model: {problem}; learn a model on this rig (collect circular, learn fit) or "
                "fix the path"
            ]
    elif cfg.model:
        problems = _writable(str(Path(cfg.model).parent), f"{src}: control.model's folder")
        return problems
    return []
