"""Who may use the dashboard: the access rule, and the real server refusing a non-local client.

The non-local client is a real TCP connection from 127.0.0.2 (bound as the source address) to
a server bound to 0.0.0.0: many checks call all of 127/8 local; ours trusts only 127.0.0.1/::1.
"""

import http.client
import socket

import pytest

from cellbot.dashboard.access import LOCAL_NAMES, TOKEN_HEADER, AccessPolicy, dashboard_names, is_local
from cellbot.dashboard.server import DashboardServer

TOKEN = "correct-horse-battery-staple"


@pytest.mark.parametrize("peer", ["127.0.0.1", "::1", "::ffff:127.0.0.1"])
def test_only_the_machine_itself_is_local(peer):
    assert is_local(peer)


@pytest.mark.parametrize(
    "peer",
    [
        "127.0.0.2",
        "127.1.2.3",
        "10.0.0.5",
        "192.168.1.20",
        "::ffff:10.0.0.5",
        "fe80::1",
        "",
        None,
        "not-an-address",
    ],
)
def test_everything_else_is_not_local(peer):
    assert not is_local(peer)


def test_policy_needs_the_token_from_other_machines():
    policy = AccessPolicy(TOKEN, {"rigpc", *LOCAL_NAMES})
    assert policy.refusal("127.0.0.1", None, "127.0.0.1:8470") == ""
    assert policy.refusal("10.0.0.5", TOKEN, "rigpc:8470") == ""
    assert "token missing or wrong" in policy.refusal("10.0.0.5", None, "rigpc:8470")
    assert "token missing or wrong" in policy.refusal("10.0.0.5", TOKEN + "x", "rigpc:8470")
    assert "set [dashboard] token" in AccessPolicy("").refusal("10.0.0.5", TOKEN, "localhost")


@pytest.mark.parametrize(
    "host", ["evil.example:8470", "evil.example", "127.0.0.1.evil.example", "", None, "rigpc.evil.example:80"]
)
def test_policy_refuses_a_host_header_naming_another_site(host):
    """DNS rebinding: the attacker's name resolves to 127.0.0.1, the peer is local, the token is right."""
    assert "does not name this dashboard" in AccessPolicy(TOKEN, {"rigpc", *LOCAL_NAMES}).refusal(
        "127.0.0.1", TOKEN, host
    )


@pytest.mark.parametrize(
    "host", ["127.0.0.1:8470", "localhost", "LocalHost:1", "[::1]:8470", "rigpc.", "RIGPC:8470"]
)
def test_policy_takes_the_dashboards_own_names(host):
    assert AccessPolicy(TOKEN, {"rigpc", *LOCAL_NAMES}).refusal("127.0.0.1", None, host) == ""


def test_dashboard_names_are_the_bind_address_loopback_and_the_allowed_ones():
    assert dashboard_names("10.1.2.3", ["Rig.Lab."]) == {"10.1.2.3", "rig.lab", *LOCAL_NAMES}
    assert socket.gethostname().lower() in dashboard_names("0.0.0.0")


@pytest.fixture
def server():
    server = DashboardServer(
        policy=AccessPolicy(TOKEN), on_request=lambda req, peer: None, hello={}, host="0.0.0.0", port=0
    )
    server.start()
    yield server
    server.stop()


def get(server, path, *, source="127.0.0.1", headers=None):
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10, source_address=(source, 0))
    try:
        conn.request("GET", path, headers=headers or {})
        response = conn.getresponse()
        return (
            response.status,
            response.read().decode(errors="replace"),
            response.getheader("Set-Cookie") or "",
        )
    finally:
        conn.close()


def test_a_non_local_client_without_the_token_is_refused(server):
    status, body, _ = get(server, "/", source="127.0.0.2")
    assert status == 403 and "token" in body
    assert get(server, "/ws", source="127.0.0.2")[0] == 403
    assert get(server, "/static/app.js", source="127.0.0.2")[0] == 403
    assert get(server, "/?token=wrong", source="127.0.0.2")[0] == 403


def test_a_non_local_client_with_the_token_is_served(server):
    status, body, cookie = get(server, f"/?token={TOKEN}", source="127.0.0.2")
    assert status == 200 and "STOP" in body
    assert "cellbot_token=" in cookie and "HttpOnly" in cookie  # the page's WebSocket presents it again
    assert get(server, "/health", source="127.0.0.2", headers={TOKEN_HEADER: TOKEN})[0] == 200
    assert get(server, "/health", source="127.0.0.2", headers={"Cookie": f"cellbot_token={TOKEN}"})[0] == 200


def test_the_rig_pc_itself_needs_no_token(server):
    status, body, _ = get(server, "/")
    assert status == 200 and "STOP" in body


def test_a_websocket_from_another_sites_page_is_refused(server):
    headers = {
        "Connection": "Upgrade",
        "Upgrade": "websocket",
        "Sec-WebSocket-Version": "13",
        "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ==",
        "Origin": "http://evil.example",
    }
    status, body, _ = get(server, "/ws", headers=headers)
    assert status == 403 and "evil.example" in body
    ok = dict(headers, Origin=f"http://127.0.0.1:{server.port}")
    assert get(server, "/ws", headers=ok)[0] == 101


def test_a_rebound_name_is_refused_for_pages_and_websockets(server):
    """evil.example re-pointed at 127.0.0.1: the page and its WebSocket (Origin matching its Host) get 403."""
    rebound = {"Host": f"evil.example:{server.port}"}
    status, body, _ = get(server, "/", headers=rebound)
    assert status == 403 and "does not name this dashboard" in body
    ws = {
        "Connection": "Upgrade",
        "Upgrade": "websocket",
        "Sec-WebSocket-Version": "13",
        "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ==",
        "Origin": f"http://evil.example:{server.port}",
        **rebound,
    }
    assert get(server, "/ws", headers=ws)[0] == 403
    assert get(server, f"/?token={TOKEN}", headers=rebound)[0] == 403  # the token does not make it ours


def test_a_taken_port_says_what_to_do():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        server = DashboardServer(
            policy=AccessPolicy(), on_request=lambda req, peer: None, hello={}, port=taken.getsockname()[1]
        )
        with pytest.raises(OSError, match="choose another \\[dashboard\\] port"):
            server.start()
