"""A node's clock: what now is and how its threads wait, on the wall clock or on the simulator's.

Every wait of a node (for input with a timeout, for a period, for its stop) goes through its bus's
clock, `wait_for(ready, timeout_s)`, and everything that makes a wait's `ready` true calls `wake()`
(an Inbox put does it itself). The node code is the same for both clocks:

- `WallClock`: monotonic time (or any `now_ns` given); a wait is a condition wait with a timeout.
- `SimulatedClock` (`[supervisor] clock = "simulated"`, PX4-style lockstep SITL): now is the newest
  SimClock the simulator published, and a timeout runs in simulated time, however long the wall
  clock runs. When every thread that waits on it waits (none has anything left to do at this time),
  the node is idle and says so in a ClockAck: its time, the earliest time it waits for, the newest
  time it heard on each topic it subscribes to and published on each. The simulator steps on only
  when every node following it is idle at the step's time and has heard everything published so far
  (`StepBarrier`), so a loaded machine runs the same steps as a quiet one, only slower.

A process that stops calls `release()`: from then on no wait blocks, so every thread reaches its
teardown, also while simulated time stands still. Waits look again every SAFETY_WAIT_S of wall time.
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from collections.abc import Callable, Iterable

from .messages import ClockAck, SimClock, SupervisorStatus

SAFETY_WAIT_S = 0.1  # wall time: a wait looks again at least this often (a stop set by a signal handler)
NEVER_NS = 2**62  # "waits for no time": only input ends the wait
CLOCK_TOPICS = (SimClock.TOPIC, ClockAck.TOPIC)  # the clock's own traffic counts as nobody's input
# per topic: how many stamps later than now wait for the clock to reach them (the latest go first)
EARLY_KEPT = 64


def timeout_ns(timeout_s: float) -> int:
    """A timeout in whole ns; any positive one at least 1 ns, so that a wait for a time a float
    rounding short of now still waits for a later step instead of returning at once, again and again."""
    return max(round(timeout_s * 1e9), 1) if timeout_s > 0 else 0


class WallClock:
    """Monotonic time (or `now_ns`); waits are condition waits with a wall-clock timeout."""

    follows_simulator = False

    def __init__(self, now_ns: Callable[[], int] = time.monotonic_ns):
        self.now_ns = now_ns
        self.condition = threading.Condition()  # re-entrant: a signal handler may wake a waiting thread
        self.released = False

    def now_s(self) -> float:
        return self.now_ns() * 1e-9

    def wait_for(self, ready: Callable[[], bool], timeout_s: float | None) -> bool:
        """Until `ready()` (True) or the timeout has passed or the clock is released (False)."""
        with self.condition:
            timeout = None if timeout_s is None else max(0.0, timeout_s)
            self.condition.wait_for(lambda: self.released or ready(), timeout)
            return ready()

    def wake(self) -> None:
        """Something a wait may be ready for has happened."""
        with self.condition:
            self.condition.notify_all()

    def release(self) -> None:
        """The process stops: no wait blocks from now on."""
        with self.condition:
            self.released = True
            self.wake()

    def attach(self, bus, node: str) -> None:
        """Nothing to follow."""

    def hold(self, held: bool) -> None:
        """Nothing to hold: wall time runs on."""

    def deliver(self, topic: str, msg, receive: Callable) -> None:
        receive(msg)

    def published(self, topic: str, t_ns: int) -> None:
        """Nothing to tell."""

    def heard_topic(self, topic: str) -> None:
        """Nothing to tell."""


class SimulatedClock(WallClock):
    """The simulator's time from SimClock messages; idle nodes say so in a ClockAck (module docstring)."""

    follows_simulator = True

    def __init__(self):
        super().__init__(self._now)
        self._now_ns = 0
        self._generation = 0  # +1 on every wake and every new time: a thread's last look is then stale
        self._waiting: dict[threading.Thread, tuple[int, float]] = {}  # thread -> (generation, deadline ns)
        self._threads: set[threading.Thread] = set()  # every thread that waited here
        self._heard: dict[str, int] = {}
        # topic -> sorted stamps later than now: heard once the clock reaches them (a message of the
        # step may come before the step's SimClock); a wall-clock stamp never is, and goes first
        self._early: dict[str, list[int]] = {}
        self._published: dict[str, int] = {}
        self._acked: tuple | None = None
        self._ack_publisher = None
        self._held = False
        self.node = ""

    def _now(self) -> int:
        return self._now_ns

    def attach(self, bus, node: str) -> None:
        """Follow the simulator's SimClock on `bus` and answer it as `node`."""
        self.node = node
        self._ack_publisher = bus.publisher(ClockAck, suffix=node)
        bus.subscribe(SimClock, callback=self._tick)

    def hold(self, held: bool) -> None:
        """While held, this node never says it is idle, so simulated time stands still once the simulator
        has stepped as far as the node's last ack allows. The controller holds it while it has nothing to
        do: the wall time a client spends between jobs (fitting a model) then passes in no simulated
        time, and the next job starts at the same simulated time however long that took."""
        with self.condition:
            if held != self._held:
                self._held, self._acked = held, None
                self.wake()

    def wait_for(self, ready: Callable[[], bool], timeout_s: float | None) -> bool:
        me = threading.current_thread()
        with self.condition:
            deadline = math.inf if timeout_s is None else self._now_ns + timeout_ns(timeout_s)
            self._threads.add(me)
            try:
                while not ready():
                    if self.released or self._now_ns >= deadline:
                        return False
                    self._waiting[me] = (self._generation, deadline)
                    self._ack_if_idle()
                    self.condition.wait(SAFETY_WAIT_S)
                return True
            finally:
                self._waiting.pop(me, None)

    def wake(self) -> None:
        with self.condition:
            self._generation += 1
            self.condition.notify_all()

    def deliver(self, topic: str, msg, receive: Callable) -> None:
        """Heard and handed on in one step, so no ack can say it was heard before a wait sees it."""
        with self.condition:
            if topic not in CLOCK_TOPICS:
                self._hear(topic, msg.t_ns)
            receive(msg)
            self.wake()

    def _hear(self, topic: str, t_ns: int) -> None:
        if t_ns <= self._now_ns:
            self._heard[topic] = max(self._heard.get(topic, -1), t_ns)
        else:
            early = self._early.setdefault(topic, [])
            bisect.insort(early, t_ns)
            del early[EARLY_KEPT:]

    def heard_topic(self, topic: str) -> None:
        """A subscription: the simulator waits until this node has heard what is published on `topic`."""
        if topic not in CLOCK_TOPICS:
            with self.condition:
                self._heard.setdefault(topic, -1)

    def published(self, topic: str, t_ns: int) -> None:
        if topic not in CLOCK_TOPICS:
            with self.condition:
                self._published[topic] = max(self._published.get(topic, -1), t_ns)

    def _tick(self, msg: SimClock) -> None:
        with self.condition:
            if msg.t_ns < self._now_ns:
                return
            if msg.t_ns == self._now_ns:
                self._acked = None  # asked again: answer again (an answer may have been lost)
            self._now_ns = msg.t_ns
            for topic, early in self._early.items():
                reached = bisect.bisect_right(early, msg.t_ns)
                if reached:
                    self._heard[topic] = max(self._heard.get(topic, -1), early[reached - 1])
                    del early[:reached]
            self.wake()

    def _ack_if_idle(self) -> None:
        """Called with the condition held by a thread about to wait: ack when every thread waits."""
        if self._held:
            return
        self._threads = {t for t in self._threads if t.is_alive()}
        if any(self._waiting.get(t, (-1, 0))[0] != self._generation for t in self._threads):
            return
        next_ns = min(min(d for _, d in self._waiting.values()), NEVER_NS)
        state = (dict(self._heard), dict(self._published), next_ns)
        if state == self._acked and self._now_ns < next_ns:
            return  # nothing new, and nothing it waits for is due yet: the last answer still holds
        self._acked = state
        if self._ack_publisher is not None:
            self._ack_publisher.put(
                ClockAck(
                    t_ns=self._now_ns,
                    node=self.node,
                    next_ns=int(next_ns),
                    heard=state[0],
                    published=state[1],
                )
            )


def clock_for(simulated: bool) -> WallClock:
    return SimulatedClock() if simulated else WallClock()


class StepBarrier:
    """The simulator's side: which followers are not done with a step yet (pure; fed ClockAcks).

    A follower is done at t when its newest ack has heard, on every topic it subscribes to, the newest
    time anyone published there (if after it joined: what came before its subscriptions never reaches
    it), and it was idle at t or later, or idle earlier with nothing due until after t. A follower that
    is gone (its node died) is not waited for."""

    def __init__(self, followers: Iterable[str]):
        self.followers = set(followers)
        self.acks: dict[str, ClockAck] = {}
        self.joined_ns: dict[str, int] = {}  # the time of each follower's first ack
        self._own: dict[str, int] = {}  # what the simulator itself published (frames)

    def ack(self, ack: ClockAck) -> None:
        if ack.node in self.followers:
            self.acks[ack.node] = ack
            self.joined_ns.setdefault(ack.node, ack.t_ns)

    def gone(self, node: str) -> None:
        self.followers.discard(node)
        self.acks.pop(node, None)

    def published(self, topic: str, t_ns: int) -> None:
        self._own[topic] = max(self._own.get(topic, -1), t_ns)

    def newest_published(self) -> dict[str, int]:
        newest = dict(self._own)
        for ack in self.acks.values():
            for topic, t_ns in ack.published.items():
                newest[topic] = max(newest.get(topic, -1), t_ns)
        return newest

    def waiting_for(self, t_ns: int) -> list[str]:
        """The followers not done at t_ns, sorted."""
        newest = self.newest_published()
        return sorted(node for node in self.followers if not self._done(node, t_ns, newest))

    def next_due_ns(self) -> int:
        """The earliest time a follower waits for (NEVER_NS without acks)."""
        return min((ack.next_ns for ack in self.acks.values()), default=NEVER_NS)

    def _done(self, node: str, t_ns: int, newest: dict[str, int]) -> bool:
        ack = self.acks.get(node)
        if ack is None:
            return False
        joined_ns = self.joined_ns[node]
        for topic, heard in ack.heard.items():
            published = newest.get(topic, -1)
            if published > joined_ns and heard < published:
                return False
        return ack.t_ns >= t_ns or ack.next_ns > t_ns


class ClockMaster:
    """The simulator's end on the bus: publishes SimClock and waits for its followers' ClockAcks.

    A follower whose liveliness token vanishes, or that the supervisor reports dead (one that never
    started has no token), is no longer waited for."""

    RESEND_S = 0.5  # wall time without progress after which the time is sent again (a lost answer)

    def __init__(self, bus, followers: Iterable[str]):
        self.barrier = StepBarrier(followers)
        self._cond = threading.Condition()
        self._clock = bus.publisher(SimClock)
        bus.subscribe(ClockAck, suffix="*", callback=self._locked(self.barrier.ack))
        bus.subscribe(SupervisorStatus, callback=self._on_status)
        bus.watch_alive(lambda node, alive: None if alive else self._locked(self.barrier.gone)(node))

    def step(self, t_ns: int, stopping: threading.Event) -> bool:
        """Publish time t_ns and wait until every follower is done with it; False when stopping first."""
        self._clock.put(SimClock(t_ns=t_ns))
        with self._cond:
            while self.barrier.waiting_for(t_ns):
                if stopping.is_set():
                    return False
                if not self._cond.wait(self.RESEND_S):
                    self._clock.put(SimClock(t_ns=t_ns))
            return True

    def published(self, topic: str, t_ns: int) -> None:
        """What the simulator publishes itself (frames): its followers must hear it too."""
        with self._cond:
            self.barrier.published(topic, t_ns)

    def next_due_ns(self) -> int:
        with self._cond:
            return self.barrier.next_due_ns()

    def _on_status(self, status: SupervisorStatus) -> None:
        for node, state in status.nodes.items():
            if state == "dead":
                self._locked(self.barrier.gone)(node)

    def _locked(self, update: Callable) -> Callable:
        def locked(arg) -> None:
            with self._cond:
                update(arg)
                self._cond.notify_all()

        return locked
