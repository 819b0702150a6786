"""Camera frames stop, or the cellbot is lost for N frames: the supervisor's verdict in simulated
time (deterministic deadlines), per the rig's on_vision_lost policy."""

import pytest

from cellbot.rig import SafetySettings
from cellbot.supervisor import SafetyMonitor

FRAME_S = 0.1  # 10 fps
EVALUATE_S = 0.01  # the supervisor evaluates on every event and at least every status period


def monitor(**safety):
    m = SafetyMonitor(["link", "vision"], SafetySettings(**safety))
    for node in ("link", "vision"):
        m.alive(node, True)
    m.firmware("connected", "")
    return m


def first_stop_s(m, until_s, start_s, feed):
    """Run simulated time from start_s; feed(m, t) at each frame time; the first time the verdict is safe."""
    t = start_s
    while t < until_s:
        for node in ("link", "vision"):
            m.heartbeat(node, t)
        if abs(t / FRAME_S - round(t / FRAME_S)) < 1e-9:
            feed(m, t)
        if m.evaluate(t).safe:
            return t
        t = round(t + EVALUATE_S, 9)
    return None


def tracking(m, t):
    m.detection(True, 0, t)


def test_frames_stopping_stops_the_field_within_the_detection_timeout():
    m = monitor(detection_timeout_ms=500)
    assert first_stop_s(m, 2.0, 0.0, tracking) is None
    last_frame_s = 2.0 - FRAME_S
    stop_s = first_stop_s(m, 5.0, 2.0, lambda m, t: None)  # no frame, no detection
    assert stop_s - last_frame_s == pytest.approx(0.5 + EVALUATE_S)
    assert "no detection for more than 500 ms" in m.evaluate(stop_s).reason
    m.detection(True, 0, stop_s + 0.05)
    assert not m.evaluate(stop_s + 0.05).safe  # frames back: released


@pytest.mark.parametrize("n", [1, 5, 12])
def test_the_cellbot_lost_for_n_frames_stops_the_field_at_the_nth_frame(n):
    m = monitor(vision_lost_frames=n)
    first_stop_s(m, 1.0, 0.0, tracking)
    lost = {"frames": 0}

    def losing(m, t):
        lost["frames"] += 1
        m.detection(False, lost["frames"], t)

    stop_s = first_stop_s(m, 5.0, 1.0, losing)
    assert stop_s == pytest.approx(1.0 + (n - 1) * FRAME_S)  # the n-th lost frame (the first one at 1.0 s)
    assert f"lost the cellbot for {n} frames" in m.evaluate(stop_s).reason


def test_hold_policy_keeps_the_field_when_vision_is_lost_or_frames_stop():
    m = monitor(on_vision_lost="hold", detection_timeout_ms=500)
    first_stop_s(m, 1.0, 0.0, tracking)
    assert first_stop_s(m, 3.0, 1.0, lambda m, t: m.detection(False, 99, t)) is None
    assert first_stop_s(m, 5.0, 3.0, lambda m, t: None) is None


def test_a_detection_timeout_shorter_than_a_frame_is_refused(tmp_path):
    from cellbot.rig import SettingsError, load_rig

    rig = tmp_path / "rig.toml"
    rig.write_text("[safety]\ndetection_timeout_ms = 20\n")
    with pytest.raises(SettingsError, match="rig.toml.*detection_timeout_ms = 20 is below 100"):
        load_rig(rig)
