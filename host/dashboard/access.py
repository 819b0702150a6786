"""Who may use the dashboard: the rig PC itself always, anyone else only with the rig's token.

"Local" is explicit and narrow: exactly 127.0.0.1 and ::1 (also as ::ffff:127.0.0.1).
Other loopback addresses (127.0.0.2, ...) are not trusted: a proxy or a container
forwarding traffic there would otherwise open the coils to the network.
"""

from __future__ import annotations

import hmac
import ipaddress

LOCAL_ADDRESSES = frozenset({ipaddress.ip_address("127.0.0.1"), ipaddress.ip_address("::1")})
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


class AccessPolicy:
    """`refusal(peer, presented)`: "" when allowed, else why (sent to the client with 403)."""

    def __init__(self, token: str = ""):
        self.token = token

    def refusal(self, peer: str | None, presented: str | None) -> str:
        if is_local(peer):
            return ""
        if not self.token:
            return (f"the dashboard serves only 127.0.0.1 and ::1 (you are {peer}); "
                    "set [dashboard] token in the rig file to allow other machines")  # fmt: skip
        if presented and hmac.compare_digest(presented.encode(), self.token.encode()):
            return ""
        return f"access token missing or wrong for {peer}: open the page as /?{TOKEN_QUERY}=<the rig's token>"
