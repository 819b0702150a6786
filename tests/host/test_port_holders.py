"""Who holds a rig's ports: what `cellbot up` names before it refuses to start (Linux /proc)."""

import socket
import subprocess
import sys

import pytest

from cellbot.port_holders import endpoint_port, rig_holders
from cellbot.rig import load_rig

LISTENER = (
    "import socket, sys, time\ns = socket.socket(); s.bind(('127.0.0.1', int(sys.argv[1]))); s.listen()\n"
    "print('ready', flush=True); time.sleep(60)\n"
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def listener():
    procs = []

    def listen(port: int) -> subprocess.Popen:
        proc = subprocess.Popen(
            [sys.executable, "-c", LISTENER, str(port)], stdout=subprocess.PIPE, text=True
        )
        assert proc.stdout.readline().strip() == "ready"
        procs.append(proc)
        return proc

    yield listen
    for proc in procs:
        proc.kill()
        proc.wait()


def rig_file(tmp_path, router_port: int, dashboard_port: int):
    path = tmp_path / "rig.toml"
    path.write_text(
        f'name = "holders"\n[bus]\nrouter = "tcp/127.0.0.1:{router_port}"\n'
        f"[dashboard]\nenabled = true\nport = {dashboard_port}\n"
    )
    return load_rig(path), str(path)


def test_a_free_rig_has_no_holders(tmp_path):
    assert rig_holders(*rig_file(tmp_path, free_port(), free_port())) == []


def test_listeners_on_the_bus_endpoint_and_the_dashboard_port_are_named_with_their_pids(tmp_path, listener):
    bus_port, dashboard_port = free_port(), free_port()
    bus, dashboard = listener(bus_port), listener(dashboard_port)
    holders = {h.pid: h for h in rig_holders(*rig_file(tmp_path, bus_port, dashboard_port))}
    assert set(holders) == {bus.pid, dashboard.pid}
    assert holders[bus.pid].what == f"listens on the bus endpoint tcp/127.0.0.1:{bus_port}"
    assert holders[dashboard.pid].what == f"listens on the dashboard port {dashboard_port}"
    assert str(holders[bus.pid]).startswith(f"pid {bus.pid} ({sys.executable} -c ")


@pytest.mark.parametrize(
    "endpoint, port",
    [
        ("tcp/127.0.0.1:7447", 7447),
        ("tcp/[::1]:7448", 7448),
        ("udp/127.0.0.1:7447", None),
        ("tcp/host", None),
    ],
)
def test_endpoint_port(endpoint, port):
    assert endpoint_port(endpoint) == port
