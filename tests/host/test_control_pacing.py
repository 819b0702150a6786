"""The controller's period starts on the state that arrives: a steady camera's state never waits for a tick,
and a faster camera keeps the mean period."""

import pytest

from cellbot.nodes.control_pacing import ControlPacing


def run(pacing: ControlPacing, arrivals: list[float]) -> list[float]:
    """Period starts for states arriving at these times, as the node's loop takes them (newest only)."""
    starts, now, i, newest = [], 0.0, 0, None
    while now < arrivals[-1]:
        now = max(now, pacing.opens_s())
        while i < len(arrivals) and arrivals[i] <= now:  # arrived while the window was shut: held
            pacing.state_arrived()
            newest, i = arrivals[i], i + 1
        held, newest = newest, None if pacing.fresh_only else newest
        deadline = pacing.deadline_s()
        if newest is None and i < len(arrivals) and arrivals[i] <= deadline:
            pacing.state_arrived()
            newest, now, i = arrivals[i], arrivals[i], i + 1
        elif newest is None:
            now, newest = max(now, deadline), held
        pacing.started(now, by_state=newest is not None)
        starts.append(now)
        newest = None
    return starts


@pytest.mark.parametrize("phase_s", [0.0, 0.03, 0.07, 0.099])
def test_a_camera_at_the_control_rate_starts_each_period_with_its_state(phase_s):
    arrivals = [phase_s + 0.1 * k for k in range(30)]
    starts = run(ControlPacing(0.1), arrivals)
    assert starts[-25:] == pytest.approx(arrivals[-25:])  # no wait for a tick, whatever the phase


def test_a_camera_faster_than_the_control_rate_keeps_the_mean_period():
    arrivals = [k / 75 for k in range(750)]  # 10 s at 75 fps
    starts = run(ControlPacing(0.1), arrivals)
    assert set(starts[2:]) <= set(arrivals)  # once it has seen the rate: every period starts on an arrival
    assert (starts[-1] - starts[10]) / (len(starts) - 11) == pytest.approx(0.1, rel=0.02)


def test_without_states_the_period_starts_on_the_clock_at_the_deadline():
    pacing = ControlPacing(0.1)
    pacing.started(0.0, by_state=False)
    assert pacing.deadline_s() == pytest.approx(0.15)
    pacing.started(0.15, by_state=False)
    assert pacing.deadline_s() == pytest.approx(0.25)  # back on the nominal grid
