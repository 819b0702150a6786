"""Who may use the dashboard: the rig PC itself always, anyone else only with the rig's token;
and only under a name of this dashboard.

"Local" is explicit and narrow: exactly 127.0.0.1 and ::1 (also as ::ffff:127.0.0.1).
Other loopback addresses (127.0.0.2, ...) are not trusted: a proxy or a container
forwarding traffic there would otherwise open the coils to the network.

The Host header must name this dashboard (loopback names, the bind address, the
machine's own names for a wildcard bind, [dashboard] allowed_hosts). A page of
evil.example whose name an attacker re-points at 127.0.0.1 (DNS rebinding) passes
the address and Origin checks, but its requests carry Host: evil.example.
"""

from __future__ import annotations

import hmac
import ipaddress
import socket
from urllib.parse import urlsplit

LOCAL_ADDRESSES = frozenset({ipaddress.ip_address("127.0.0.1"), ipaddress.ip_address("::1")})
LOCAL_NAMES = frozenset({"127.0.0.1", "::1", "localhost"})
WILDCARD_BINDS = ("", "0.0.0.0", "::")
TOKEN_QUERY = "token"
TOKEN_COOKIE = "cellbot_token"
TOKEN_HEADER = "X-Cellbot-Token"


def is_local(peer: str | None) -> bool:
    """True only for 127.0.0.1 and ::1 (an IPv4-mapped 127.0.0.1 included)."""
    if not peer:
        return False
    try:
        address = ipaddress.ip_address(peer.split("%", 1)[0])
    except ValueError:
        return False
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        address = address.ipv4_mapped
    return address in LOCAL_ADDRESSES


def host_name(header: str | None) -> str:
    """The name in a Host header, lower case, without port or brackets ("" when unreadable)."""
    try:
        return (urlsplit(f"//{header or ''}").hostname or "").rstrip(".")
    except ValueError:
        return ""


def dashboard_names(bind: str, allowed: list[str] | tuple = ()) -> set[str]:
    """The names a browser may use for a dashboard bound to `bind` (see the module docstring)."""
    names = set(LOCAL_NAMES) | {n.lower().rstrip(".") for n in allowed}
    if bind not in WILDCARD_BINDS:
        return names | {bind.lower()}
    hostname = socket.gethostname()
    names |= {hostname.lower(), socket.getfqdn().lower()}
    try:
        names |= {info[4][0] for info in socket.getaddrinfo(hostname, None)}
    except OSError:
        pass
    return names


class AccessPolicy:
    """`refusal(peer, presented, host)`: "" when allowed, else why (sent to the client with 403)."""

    def __init__(self, token: str = "", hosts: set[str] | frozenset = LOCAL_NAMES):
        self.token = token
        self.hosts = frozenset(hosts)

    def refusal(self, peer: str | None, presented: str | None, host: str | None) -> str:
        if host_name(host) not in self.hosts:
            return (
                f"Host {host!r} does not name this dashboard (one of {', '.join(sorted(self.hosts))}); "
                "open it by one of those, or add the name to [dashboard] allowed_hosts in the rig file"
            )
        if is_local(peer):
            return ""
        if not self.token:
            return (
                f"the dashboard serves only 127.0.0.1 and ::1 (you are {peer}); "
                "set [dashboard] token in the rig file to allow other machines"
            )
        if presented and hmac.compare_digest(presented.encode(), self.token.encode()):
            return ""
        return f"access token missing or wrong for {peer}: open the page as /?{TOKEN_QUERY}=<the rig's token>"
