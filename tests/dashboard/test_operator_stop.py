"""The supervisor's operator STOP (what the dashboard's button asks for) and the rig's [dashboard] section."""

import pytest

from cellbot.rig import DashboardSettings, SettingsError, load_rig
from cellbot.supervisor import SafetyMonitor, supervised_nodes

NODES = ["link", "vision", "controller"]


def healthy_monitor(now_s=10.0) -> SafetyMonitor:
    monitor = SafetyMonitor(NODES)
    for node in NODES:
        monitor.alive(node, True)
        monitor.heartbeat(node, now_s)
    monitor.firmware("connected", "")
    monitor.detection(True, 0)
    return monitor


def test_an_operator_stop_holds_the_field_off_until_released():
    monitor = healthy_monitor()
    assert not monitor.evaluate(10.05).safe
    monitor.operator(True, "dashboard (127.0.0.1)")
    verdict = monitor.evaluate(10.05)
    assert verdict.safe and verdict.reason == "operator STOP (dashboard (127.0.0.1))"
    monitor.detection(True, 0)  # every other rule holding does not release it
    monitor.firmware("connected", "")
    assert monitor.evaluate(10.06).safe
    monitor.operator(False, "")
    assert not monitor.evaluate(10.07).safe


def test_an_operator_stop_is_reported_before_other_problems():
    monitor = healthy_monitor()
    monitor.exited("vision", "exit code 1")
    monitor.operator(True, "")
    assert monitor.evaluate(10.05).reason == "operator STOP (operator)"
    monitor.operator(False, "")
    assert "vision died" in monitor.evaluate(10.05).reason  # releasing never hides a real problem


def write_rig(tmp_path, dashboard: str):
    path = tmp_path / "rig.toml"
    path.write_text(f'name = "d"\n[supervisor]\nnodes = ["link"]\n[dashboard]\n{dashboard}\n')
    return path


def test_an_enabled_dashboard_is_started_and_watched_like_any_node(tmp_path):
    assert supervised_nodes(load_rig(write_rig(tmp_path, "enabled = false"))) == ["link"]
    assert supervised_nodes(load_rig(write_rig(tmp_path, "enabled = true"))) == ["link", "dashboard"]


def test_dashboard_defaults_serve_only_this_machine():
    assert not DashboardSettings().enabled  # off unless the rig file turns it on
    cfg = load_rig().dashboard  # the shipped rig turns it on: on loopback, without a token
    assert cfg.enabled and cfg.bind == "127.0.0.1" and cfg.token == ""


@pytest.mark.parametrize(
    "text, match",
    [
        ('bind = "0.0.0.0"', r"rig.toml: dashboard: bind = '0.0.0.0' serves other machines: set token"),
        ("port = 70000", r"dashboard: port = 70000 is above 65535"),
        ("jpeg_quality = 0", r"dashboard: jpeg_quality = 0 is below 1"),
        ("stream_fps = 0", r"dashboard: stream_fps = 0.0 is not above 0.0"),
        ("tokn = 'x'", r"dashboard: unknown key\(s\) tokn"),
    ],
)
def test_bad_dashboard_settings_name_the_file_and_field(tmp_path, text, match):
    with pytest.raises(SettingsError, match=match):
        load_rig(write_rig(tmp_path, text))


def test_a_remote_bind_with_a_token_loads(tmp_path):
    cfg = load_rig(write_rig(tmp_path, 'bind = "0.0.0.0"\ntoken = "long-random"')).dashboard
    assert cfg.bind == "0.0.0.0" and cfg.token == "long-random"
