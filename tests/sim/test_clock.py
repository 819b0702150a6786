"""The clock interface: lockstep time moves only when told; real time follows time.monotonic_ns."""

import time

import pytest

from cellbot.sim.clock import Clock, LockstepClock, RealTimeClock


def test_lockstep_clock_starts_where_told_and_moves_only_forward():
    clock = LockstepClock(start_ns=5_000)
    assert clock.now_ns() == 5_000
    clock.sleep_until_ns(2_000)  # the past: no change
    assert clock.now_ns() == 5_000
    clock.sleep_until(0.25)
    assert clock.now_ns() == 250_000_000
    assert clock.now_s() == pytest.approx(0.25)


def test_lockstep_advance_and_sleep_add_up_exactly_in_nanoseconds():
    clock = LockstepClock()
    for _ in range(1000):
        clock.advance(0.001)
    clock.sleep(0.5)
    assert clock.now_ns() == 1_500_000_000


def test_lockstep_refuses_to_run_backwards_or_start_negative():
    with pytest.raises(ValueError, match="only moves forward"):
        LockstepClock().advance(-0.1)
    with pytest.raises(ValueError, match="forward"):
        LockstepClock().advance(float("nan"))
    with pytest.raises(ValueError, match="starts at 0"):
        LockstepClock(start_ns=-1)


def test_real_time_clock_follows_monotonic_time_and_sleeps_until_a_deadline():
    clock = RealTimeClock()
    before = time.monotonic_ns()
    now = clock.now_ns()
    deadline = now + 2_000_000
    clock.sleep_until_ns(deadline)
    assert before <= now
    assert time.monotonic_ns() >= deadline  # never wakes early (how late is the machine's business)
    clock.sleep_until_ns(0)  # a past deadline returns at once without error


def test_both_clocks_implement_the_one_interface():
    for clock in (RealTimeClock(), LockstepClock()):
        assert isinstance(clock, Clock)
        assert isinstance(clock.now_ns(), int)
        assert isinstance(clock.now_s(), float)
