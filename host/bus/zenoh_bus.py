"""Thin Eclipse Zenoh adapter: typed publish/subscribe, liveliness, clean shutdown.

Topology (sandbox-safe by default): one process opens the session in `router`
mode and listens on `tcp/127.0.0.1:<port>` (the supervisor, or `cellbot sim`
when run alone); every other node is a `client` of it (the router routes
between clients; peers would need gossip to find each other). Multicast and
gossip scouting are off, so nothing leaves the machine unless the rig file names
other endpoints (multi-machine labs: see docs/bus.md).

Large payloads (camera frames) are written into a zenoh shared-memory pool of
their publisher and travel by reference, also from client to client through the
router (measured: a 5 MB frame reaches a subscriber's callback in ~2.5 ms, ~5.5 ms
as a plain payload, which zenoh copies twice more on the way; docs/bus.md).
"""

from __future__ import annotations

import json
import time
from collections import deque
from collections.abc import Callable

import zenoh

try:
    from zenoh import shm as _shm
except ImportError:  # a zenoh build without shared memory: payloads go as plain copies
    _shm = None  # type: ignore[assignment]

from .clock import WallClock
from .config import BusConfig, BusCredentialsError, BusUnavailable, read_setting_file
from .messages import BusMessage, BusMessageError, Frame


def zenoh_config(config: BusConfig, as_router: bool, node: str = "") -> zenoh.Config:
    """The zenoh session settings of one node (or the router) for this bus."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps("router" if as_router else "client"))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    cfg.insert_json5("transport/link/tx/lease", str(config.lease_ms))
    if as_router:
        cfg.insert_json5("listen/endpoints", json.dumps([config.router]))
        cfg.insert_json5("connect/endpoints", "[]")
        if config.access_control_file:
            if not config.credentials_file:
                raise BusCredentialsError(
                    f"bus.access_control_file {config.access_control_file} names identities, "
                    "but bus.credentials_file is empty: set it (docs/safety.md)"
                )
            cfg.insert_json5(
                "access_control", read_setting_file(config.access_control_file, "bus.access_control_file")
            )
    else:
        cfg.insert_json5("listen/endpoints", "[]")
        cfg.insert_json5("connect/endpoints", json.dumps([config.router]))
    if config.credentials_file:
        cfg.insert_json5("transport/auth/usrpwd", json.dumps(config.login(node, as_router)))
    return cfg


class Inbox:
    """Messages of one subscription, handed to the node's own thread.

    `newest_only` keeps just the last message (a controller wants the newest
    state, vision the newest frame); otherwise up to `depth` are queued and the
    oldest are dropped (counted in `dropped`).
    """

    def __init__(self, depth: int, clock: WallClock | None = None):
        """`clock`: the node's (cellbot.bus.clock), whose time the timeouts run in; wall time without."""
        self._items: deque = deque(maxlen=depth)
        self._clock = clock or WallClock()
        self._cond = self._clock.condition
        self.dropped = 0
        self.errors = 0

    def put(self, item) -> None:
        with self._cond:
            if len(self._items) == self._items.maxlen:
                self.dropped += 1
            self._items.append(item)
            self._clock.wake()

    def get(self, timeout_s: float | None = None):
        """The next message, or None when none arrives within the timeout."""
        with self._cond:
            if not self._items and not self._clock.wait_for(lambda: bool(self._items), timeout_s):
                return None
            return self._items.popleft()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait until a message is queued, without taking it; False when none came within the timeout."""
        with self._cond:
            return bool(self._items) or self._clock.wait_for(lambda: bool(self._items), timeout_s)

    def drain(self) -> list:
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items


class SharedMemoryPool:
    """A publisher's zenoh shared-memory pool: a payload copied in once travels by reference.

    Zenoh's implicit shared memory (on for payloads over 3 kB) copies the payload into the
    Rust side and again into its own pool; this writes it straight into a pool sized for a few
    payloads of the largest size seen. When the pool is full (receivers still hold every
    buffer) or shared memory is unavailable, `wrap` returns the payload itself: it is sent as
    a plain copy, nothing is lost.
    """

    MIN_BYTES = 64 * 1024  # below this a plain copy costs less than an allocation in the pool
    PAYLOADS = 4  # the pool holds this many of the largest payload

    def __init__(self):
        self._provider = None
        self._payload_bytes = 0

    def wrap(self, payload: bytes | bytearray):
        n = len(payload)
        if n < self.MIN_BYTES or _shm is None:
            return payload
        if n > self._payload_bytes:
            try:  # a pool slot takes a little more than its payload: one spare slot
                self._provider = _shm.ShmProvider.default_backend((self.PAYLOADS + 1) * n)
            except zenoh.ZError:
                return payload
            self._payload_bytes = n
        try:
            buffer = self._provider.alloc(n, _shm.GarbageCollect())
        except zenoh.ZError:
            return payload
        buffer[0:n] = payload
        return buffer


class Publisher:
    """Publishes one message type, stamping `t_ns` (if unset) and `seq`."""

    def __init__(self, bus: Bus, key: str, topic: str):
        self._pub = bus.session.declare_publisher(key)
        self._clock = bus.clock
        self._topic = topic
        self._shared_memory = SharedMemoryPool()
        self._frame_buffer: bytearray | None = (
            None  # the last large frame's, reused: zenoh copies before put returns
        )
        self.key = key
        self.seq = 0

    def put(self, msg: BusMessage | Frame) -> None:
        self.seq += 1
        msg.seq = self.seq
        if not msg.t_ns:
            msg.t_ns = self._clock.now_ns()
        payload: bytes | bytearray
        if isinstance(msg, Frame):
            payload = frame = msg.encode(into=self._frame_buffer)
            if (
                len(frame) >= SharedMemoryPool.MIN_BYTES
            ):  # small ones (tracking windows) are cheap to allocate
                self._frame_buffer = frame
        else:
            payload = msg.encode()
        self._pub.put(self._shared_memory.wrap(payload))
        self._clock.published(self._topic, msg.t_ns)

    def wait_for_subscriber(self, timeout_s: float) -> bool:
        """True once some subscriber on the bus matches this key (then a put reaches it)."""
        deadline = time.monotonic() + timeout_s
        # zenoh's stub says bool; the property returns a MatchingStatus
        while not self._pub.matching_status.matching:  # type: ignore[attr-defined]
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def close(self) -> None:
        self._pub.undeclare()


class Bus:
    """One node's session on the bus. Use as a context manager: it always closes."""

    def __init__(
        self,
        config: BusConfig,
        node: str,
        *,
        as_router: bool = False,
        clock: WallClock | None = None,
        connect_timeout_s: float = 5.0,
    ):
        """`clock`: the node's time (cellbot.bus.clock); the wall clock by default."""
        self.config = config
        self.node = node
        self.clock = clock or WallClock()
        self.clock_ns = self.clock.now_ns
        self.session = _open(config, node, as_router, connect_timeout_s)
        self._closables: list = []
        self.clock.attach(self, node)

    def key(self, topic: str) -> str:
        return self.config.key(topic)

    def publisher(self, msg_type: type[BusMessage] | type[Frame], suffix: str = "") -> Publisher:
        pub = Publisher(self, self.key(topic_of(msg_type, suffix)), msg_type.TOPIC)
        self._closables.append(pub)
        return pub

    def subscribe(
        self,
        msg_type: type[BusMessage] | type[Frame],
        *,
        suffix: str = "",
        newest_only: bool = False,
        depth: int = 256,
        callback: Callable | None = None,
    ) -> Inbox:
        """Subscribe to a typed topic; messages arrive decoded in the returned Inbox
        (or are handed to `callback` on zenoh's thread, which must be quick)."""
        inbox = Inbox(1 if newest_only else depth, self.clock)
        self.clock.heard_topic(msg_type.TOPIC)

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                msg = msg_type.decode(sample.payload.to_bytes())
            except BusMessageError:
                inbox.errors += 1
                return
            self.clock.deliver(msg_type.TOPIC, msg, callback or inbox.put)

        self._closables.append(
            self.session.declare_subscriber(self.key(topic_of(msg_type, suffix)), on_sample)
        )
        return inbox

    def subscribe_raw(self, key_expr: str, callback: Callable[[str, bytes], None]) -> None:
        """Every sample under a key expression, undecoded (the recorder's view)."""
        sub = self.session.declare_subscriber(
            key_expr,
            lambda s: (
                callback(str(s.key_expr), s.payload.to_bytes()) if s.kind == zenoh.SampleKind.PUT else None
            ),
        )
        self._closables.append(sub)

    def put_raw(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload)

    def serve(self, service: str, handler: Callable[[bytes], bytes]) -> None:
        """Answer requests on `svc/<service>`: handler(request bytes) -> reply bytes (on zenoh's thread)."""

        def on_query(query: zenoh.Query) -> None:
            request = query.payload.to_bytes() if query.payload is not None else b""
            query.reply(query.key_expr, handler(request))

        self._closables.append(self.session.declare_queryable(self.key(f"svc/{service}"), on_query))

    def request(self, service: str, payload: bytes = b"", timeout_s: float = 2.0) -> bytes | None:
        """The first reply of the node serving `svc/<service>`, or None when nobody answers in time."""
        for reply in self.session.get(self.key(f"svc/{service}"), payload=payload, timeout=timeout_s):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
        return None

    def declare_alive(self) -> None:
        """A liveliness token `alive/<node>`: the supervisor sees this node die."""
        self.declare_token(f"alive/{self.node}")

    def watch_alive(self, callback: Callable[[str, bool], None]) -> None:
        """callback(node, alive) for every node token appearing or vanishing (history included)."""
        self.watch_tokens("alive", callback)

    def declare_token(self, topic: str) -> None:
        """A liveliness token on `topic`: it vanishes when this session ends, however the process ends."""
        self._closables.append(self.session.liveliness().declare_token(self.key(topic)))

    def watch_tokens(self, folder: str, callback: Callable[[str, bool], None]) -> None:
        """callback(name, alive) for every token `<folder>/<name>` appearing or vanishing (history included)."""
        prefix = self.key(f"{folder}/")

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr)[len(prefix) :], sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(self.key(f"{folder}/*"), on_sample, history=True)
        self._closables.append(sub)

    def close(self) -> None:
        for item in reversed(self._closables):
            try:
                (item.close if isinstance(item, Publisher) else item.undeclare)()
            except zenoh.ZError:
                pass
        self._closables.clear()
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _open(config: BusConfig, node: str, as_router: bool, timeout_s: float) -> zenoh.Session:
    """Open the session; a client retries until the router is up or the timeout ends."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(zenoh_config(config, as_router, node))
        except zenoh.ZError as exc:
            if as_router:
                raise BusUnavailable(
                    f"cannot listen on {config.router} ({exc}); is another router running there?"
                ) from None
            if time.monotonic() >= deadline:
                raise BusUnavailable(
                    f"no bus router at {config.router}: start `cellbot up --rig FILE` (or `cellbot sim`) first, "
                    "or set [bus] router in the rig file (a router with bus.credentials_file also refuses a node "
                    "whose name and password are not in that file)"
                ) from None
            time.sleep(0.1)


def topic_of(msg_type: type[BusMessage] | type[Frame], suffix: str) -> str:
    """The topic a message type travels on, below `cellbot/<rig>/` (with a sub-topic when given)."""
    return f"{msg_type.TOPIC}/{suffix}" if suffix else msg_type.TOPIC
