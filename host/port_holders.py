"""Which processes hold a rig's resources: its bus endpoint, serial port, dashboard port.

`cellbot up` asks before it starts, so that a second stack (or the nodes of one
whose supervisor died) never shares the bus, the coil driver or the dashboard
with a new one. A listening socket on the bus or dashboard port is in the way
whoever holds it; a connection to the bus or an open serial port counts only
for another stack's nodes (a simulator keeps its own pty open by design).
Linux only (it reads /proc); elsewhere it finds nothing.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

PROC = Path("/proc")
TCP_LISTEN = "0A"


@dataclass(frozen=True)
class Holder:
    pid: int
    command: str
    what: str  # e.g. "listens on the bus endpoint tcp/127.0.0.1:7447"

    def __str__(self) -> str:
        return f"pid {self.pid} ({self.command}) {self.what}"


def rig_holders(rig, rig_file: str) -> list[Holder]:
    """Processes other than this one that hold what the rig's stack needs, or run its nodes."""
    found: list[Holder] = []
    router_port = endpoint_port(rig.bus.router)
    if router_port is not None:
        found += _socket_holders(
            router_port, listening=True, what=f"listens on the bus endpoint {rig.bus.router}"
        )
        found += _socket_holders(
            router_port,
            listening=False,
            what=f"is connected to the bus endpoint {rig.bus.router}",
            nodes_only=True,
        )
    if not rig.simulated and rig.serial.port:
        real = os.path.realpath(rig.serial.port)
        found += _fd_holders(
            lambda target: target == real, f"has the serial port {rig.serial.port} open", nodes_only=True
        )
    if rig.dashboard.enabled and rig.dashboard.port:
        found += _socket_holders(
            rig.dashboard.port, listening=True, what=f"listens on the dashboard port {rig.dashboard.port}"
        )
    found += _nodes_of(rig_file)
    unique: dict[int, Holder] = {}
    for holder in found:
        unique.setdefault(holder.pid, holder)
    unique.pop(os.getpid(), None)
    return list(unique.values())


def endpoint_port(endpoint: str) -> int | None:
    """The TCP port of a zenoh endpoint such as tcp/127.0.0.1:7447 (None for other transports)."""
    proto, _, address = endpoint.partition("/")
    port = address.rsplit(":", 1)[-1]
    return int(port) if proto == "tcp" and port.isdigit() else None


def _socket_holders(port: int, *, listening: bool, what: str, nodes_only: bool = False) -> list[Holder]:
    inodes = set()
    for table in ("tcp", "tcp6"):
        try:
            lines = (PROC / "net" / table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            local, remote, state, inode = fields[1], fields[2], fields[3], fields[9]
            if listening and state == TCP_LISTEN and int(local.rsplit(":", 1)[1], 16) == port:
                inodes.add(f"socket:[{inode}]")
            elif not listening and state != TCP_LISTEN and int(remote.rsplit(":", 1)[1], 16) == port:
                inodes.add(f"socket:[{inode}]")
    return _fd_holders(lambda target: target in inodes, what, nodes_only) if inodes else []


def _fd_holders(matches, what: str, nodes_only: bool = False) -> list[Holder]:
    found = []
    for pid in _pids():
        if nodes_only and (_cellbot_args(pid) or [""])[0] != "node":
            continue
        try:
            fds = os.listdir(PROC / str(pid) / "fd")
        except OSError:  # gone, or another user's
            continue
        for fd in fds:
            try:
                target = os.readlink(PROC / str(pid) / "fd" / fd)
            except OSError:
                continue
            if matches(target):
                found.append(Holder(pid, _command(pid), what))
                break
    return found


def _nodes_of(rig_file: str) -> list[Holder]:
    """`cellbot up / node / sim` processes started with this rig file (a dead supervisor's nodes too)."""
    wanted = os.path.realpath(rig_file)
    found = []
    for pid in _pids():
        args = _cellbot_args(pid)
        if not args or args[0] not in ("up", "node", "sim") or "--rig" not in args[:-1]:
            continue
        rig = args[args.index("--rig") + 1]
        try:
            cwd = os.readlink(PROC / str(pid) / "cwd")
        except OSError:
            continue
        if os.path.realpath(os.path.join(cwd, rig)) == wanted:
            found.append(Holder(pid, _command(pid), f"runs this rig file {rig_file}"))
    return found


def _pids() -> list[int]:
    try:
        return [int(entry) for entry in os.listdir(PROC) if entry.isdigit()]
    except OSError:
        return []


def _args(pid: int) -> list[str]:
    try:
        return (PROC / str(pid) / "cmdline").read_bytes().decode(errors="replace").split("\0")[:-1]
    except OSError:
        return []


def _cellbot_args(pid: int) -> list[str] | None:
    """The arguments after `cellbot` (the entry point or `python -m cellbot.cli`); None for other programs."""
    args = _args(pid)
    for i, arg in enumerate(args):
        if arg == "cellbot.cli" or os.path.basename(arg) == "cellbot":
            return args[i + 1 :]
    return None


def _command(pid: int) -> str:
    """A short command line: `cellbot node link --rig rig.toml` for ours."""
    args = _cellbot_args(pid)
    return " ".join(["cellbot", *args]) if args is not None else (" ".join(_args(pid))[:80] or "?")
