"""The in-process bus: the zenoh Bus's API, delivered at once, in subscription order, without copies."""

import numpy as np

from cellbot.bus.config import BusConfig
from cellbot.bus.local_bus import LocalBus
from cellbot.bus.messages import Detection, FieldRequest, Frame, RobotState


def make_bus(now_ns):
    return LocalBus(BusConfig(rig="localtest"), clock_ns=lambda: now_ns[0])


def test_a_put_reaches_every_subscriber_at_once_in_the_order_they_subscribed():
    now_ns = [5_000]
    bus = make_bus(now_ns)
    seen = []
    first = bus.subscribe(RobotState, callback=lambda m: seen.append(("first", m.seq)))
    queued = bus.subscribe(RobotState)
    bus.subscribe(RobotState, callback=lambda m: seen.append(("last", m.seq)))
    other = bus.subscribe(Detection)
    publisher = bus.publisher(RobotState)
    for _ in range(3):
        publisher.put(RobotState(x_um=1.0))
    assert first.get(0) is None  # a callback subscription queues nothing
    assert seen == [("first", 1), ("last", 1), ("first", 2), ("last", 2), ("first", 3), ("last", 3)]
    assert [m.seq for m in queued.drain()] == [1, 2, 3] and other.get(0) is None


def test_messages_are_stamped_from_the_given_clock_unless_they_carry_a_time():
    now_ns = [1_000]
    bus = make_bus(now_ns)
    inbox = bus.subscribe(FieldRequest)
    publisher = bus.publisher(FieldRequest)
    publisher.put(FieldRequest(source="t"))
    now_ns[0] = 2_000
    publisher.put(FieldRequest(t_ns=7, source="t"))
    assert [(m.t_ns, m.seq) for m in inbox.drain()] == [(1_000, 1), (7, 2)]


def test_a_frame_arrives_as_the_same_object_with_its_pixels_uncopied():
    bus = make_bus([1])
    newest = bus.subscribe(Frame, newest_only=True)
    pixels = np.zeros((4, 6), np.uint8)
    frame = Frame(10, 0, pixels, 3, 2)
    bus.publisher(Frame).put(frame)
    got = newest.get(0)
    assert got is frame and got.pixels is pixels


def test_newest_only_keeps_the_last_and_counts_the_dropped():
    bus = make_bus([1])
    newest = bus.subscribe(RobotState, newest_only=True)
    publisher = bus.publisher(RobotState)
    for x in range(4):
        publisher.put(RobotState(x_um=float(x)))
    assert newest.get(0).x_um == 3.0 and newest.dropped == 3 and newest.get(0) is None


def test_two_runs_deliver_the_same_sequence():
    def run():
        now_ns = [0]
        bus = make_bus(now_ns)
        log = []
        bus.subscribe(RobotState, callback=lambda m: log.append(("state", m.t_ns, m.seq, m.x_um)))
        bus.subscribe(Detection, callback=lambda m: log.append(("detection", m.t_ns, m.seq)))
        states, detections = bus.publisher(RobotState), bus.publisher(Detection)
        for k in range(20):
            now_ns[0] = k * 100_000_000
            (states if k % 3 else detections).put(RobotState(x_um=k) if k % 3 else Detection())
        return log

    assert run() == run()


def test_services_answer_in_the_callers_thread_and_tokens_are_seen_by_watchers():
    bus = make_bus([1])
    assert bus.request("controller/job", b"x") is None  # nobody serves it
    bus.serve("controller/job", lambda payload: payload.upper())
    assert bus.request("controller/job", b"job") == b"JOB"
    seen = []
    bus.declare_token("client/a")
    bus.watch_tokens("client", lambda name, alive: seen.append((name, alive)))
    bus.declare_token("client/b")
    bus.close()
    assert seen == [("a", True), ("b", True), ("a", False), ("b", False)]
