"""Where the bus lives: the rig's endpoints and access-control files, as plain data.

Kept apart from the zenoh adapter so that reading a rig file (cellbot.rig) never loads zenoh.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import DeviceError


@dataclass
class BusConfig:
    """Where the bus lives. `router` is the endpoint every node meets at."""

    rig: str = "sim"
    router: str = "tcp/127.0.0.1:7447"
    lease_ms: int = 1000  # a frozen (SIGSTOPped) node is declared dead after about this long
    access_control_file: str = ""  # zenoh ACL (json5), applied by the router; see host/rigs/acl-example.json5
    # usrpwd dictionary, one `name:password` per line, kept out of the repo (chmod 600): the router
    # admits only these identities and every node logs in as its own name (docs/safety.md)
    credentials_file: str = ""

    def key(self, topic: str) -> str:
        return f"cellbot/{self.rig}/{topic}"

    def login(self, node: str, as_router: bool) -> dict:
        """This node's usrpwd settings: its own name and password (the router also checks everyone's)."""
        where = f"bus.credentials_file {self.credentials_file}"
        passwords = {}
        for number, line in enumerate(
            read_setting_file(self.credentials_file, "bus.credentials_file").splitlines(), 1
        ):
            name, sep, password = line.strip().partition(":")
            if line.strip() and not (sep and name and password):
                raise BusCredentialsError(f"{where} line {number}: expected `name:password`")
            passwords[name] = password
        if node not in passwords:
            raise BusCredentialsError(
                f"{where} has no entry for node {node!r}; add a line `{node}:<password>`"
            )
        login = {"user": node, "password": passwords[node]}
        return {**login, "dictionary_file": str(self.credentials_file)} if as_router else login


class BusUnavailable(DeviceError, ConnectionError):
    """No router answers at the rig's bus endpoint."""


class BusCredentialsError(BusUnavailable):
    """The bus's access-control or credentials file is missing or malformed."""


def read_setting_file(path: str, setting: str) -> str:
    """A file a bus setting names (one line saying which setting when it cannot be read)."""
    try:
        return Path(path).read_text()
    except OSError as exc:
        raise BusCredentialsError(
            f"{setting} {path}: cannot read it ({exc.strerror}); fix the path in the rig file"
        ) from None
