"""The simulated clock's two ends without zenoh: a follower's SimulatedClock (fed SimClock ticks, its
ClockAcks caught) and the simulator's StepBarrier (fed ClockAcks)."""

import queue
import threading
import time

import pytest

from cellbot.bus.clock import NEVER_NS, SimulatedClock, StepBarrier, timeout_ns
from cellbot.bus.messages import ClockAck, FieldRequest, SimClock
from cellbot.nodes.realtime import DeadlineTimer

WAIT_S = 10.0  # wall time: only a broken clock lets a test wait this long


class FakeBus:
    """What a clock attaches to: the SimClock callback kept, the acks queued."""

    def __init__(self):
        self.acks: queue.Queue = queue.Queue()
        self.tick = None

    def publisher(self, msg_type, suffix=""):
        return self

    def put(self, msg):
        self.acks.put(msg)

    def subscribe(self, msg_type, *, callback):
        self.tick = callback


def follower() -> tuple[SimulatedClock, FakeBus]:
    clock, bus = SimulatedClock(), FakeBus()
    clock.attach(bus, "node")
    return clock, bus


def ack_at(bus: FakeBus, t_ns: int) -> ClockAck:
    """The first ack the follower sends at t_ns."""
    while True:
        ack = bus.acks.get(timeout=WAIT_S)
        if ack.t_ns == t_ns:
            return ack


def test_a_positive_timeout_waits_at_least_a_nanosecond():
    assert timeout_ns(1e-12) == 1 and timeout_ns(0.005) == 5_000_000 and timeout_ns(0.0) == 0


def test_a_wait_times_out_in_simulated_time_and_the_idle_follower_says_what_it_waits_for():
    clock, bus = follower()
    done = queue.Queue()
    threading.Thread(target=lambda: done.put(clock.wait_for(lambda: False, 0.010)), daemon=True).start()
    assert ack_at(bus, 0).next_ns == 10_000_000  # holds until then: no new ack at 5 ms
    bus.tick(SimClock(t_ns=10_000_000))
    assert done.get(timeout=WAIT_S) is False


def test_a_message_stamped_after_now_counts_as_heard_once_the_clock_reaches_it():
    clock, bus = follower()
    clock.heard_topic(FieldRequest.TOPIC)
    got = []
    clock.deliver(FieldRequest.TOPIC, FieldRequest(t_ns=5_000_000), got.append)
    threading.Thread(target=lambda: clock.wait_for(lambda: False, None), daemon=True).start()
    assert ack_at(bus, 0).heard == {FieldRequest.TOPIC: -1} and len(got) == 1
    bus.tick(SimClock(t_ns=5_000_000))
    assert ack_at(bus, 5_000_000).heard == {FieldRequest.TOPIC: 5_000_000}


def test_the_deadline_timer_runs_once_per_period_on_the_simulated_clock():
    clock, bus = follower()
    runs = []
    timer = DeadlineTimer("test", 0.005, runs.append, clock)
    timer.start()
    ack_at(bus, 0)
    for k in range(1, 41):  # 5 ms steps: float sums of 0.005 fall a rounding short of some of them
        bus.tick(SimClock(t_ns=k * 5_000_000))
        assert ack_at(bus, k * 5_000_000).next_ns == (k + 1) * 5_000_000
    timer.stop()
    assert len(runs) == 41


def test_a_timer_with_a_due_time_runs_on_every_step_and_at_its_due_time_and_says_when():
    clock, bus = follower()
    runs, due_ns = [], [30_000_000]
    timer = DeadlineTimer("test", 0.005, runs.append, clock, next_due=lambda: due_ns[0] * 1e-9)
    timer.start()
    assert ack_at(bus, 0).next_ns == 30_000_000  # not a period (5 ms) on
    bus.tick(SimClock(t_ns=10_000_000))  # a step of someone else's: what the work waits for may have come
    deadline = time.monotonic() + WAIT_S
    while len(runs) < 2 and time.monotonic() < deadline:  # no new ack: its answer (30 ms) still holds
        time.sleep(0.001)
    due_ns[0] = 0  # a due time already past: the next step, not a spin at this one
    bus.tick(SimClock(t_ns=30_000_000))
    assert ack_at(bus, 30_000_000).next_ns == 30_000_001
    timer.stop()
    assert runs == pytest.approx([0.0, 0.01, 0.03], abs=1e-12)


def test_a_held_follower_never_says_it_is_idle_until_it_lets_go():
    clock, bus = follower()
    clock.hold(True)
    threading.Thread(target=lambda: clock.wait_for(lambda: False, 0.010), daemon=True).start()
    with pytest.raises(queue.Empty):
        bus.acks.get(timeout=0.5)  # the simulator cannot step past it
    clock.hold(False)
    assert ack_at(bus, 0).next_ns == 10_000_000


def test_the_barrier_waits_for_every_follower_to_be_idle_and_to_have_heard_what_was_published():
    barrier = StepBarrier(["a", "b"])
    assert barrier.waiting_for(0) == ["a", "b"]
    barrier.ack(ClockAck(t_ns=0, node="a", next_ns=NEVER_NS, heard={"cmd": -1}))
    barrier.ack(ClockAck(t_ns=0, node="b", next_ns=10, heard={}, published={"cmd": 0}))
    assert barrier.waiting_for(0) == [] and barrier.next_due_ns() == 10
    barrier.ack(ClockAck(t_ns=5, node="b", next_ns=10, heard={}, published={"cmd": 5}))
    assert barrier.waiting_for(5) == ["a"]  # idle since 0 with nothing due, but not heard b's command yet
    barrier.ack(ClockAck(t_ns=5, node="a", next_ns=NEVER_NS, heard={"cmd": 5}))
    assert barrier.waiting_for(5) == [] and barrier.waiting_for(10) == ["b"]  # b has 10 to do
    barrier.gone("b")
    assert barrier.waiting_for(10) == []
