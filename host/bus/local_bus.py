"""The bus inside one process: the zenoh `Bus`'s publish/subscribe API, delivered at once, in order.

The lockstep rig (cellbot.workflow.lockstep) runs the node step functions of the
live stack in one process on this bus. A `put` hands the message object itself
to every subscriber of its key, synchronously and in the order they subscribed:
no serialisation, no copy of a frame's pixels, no thread, so a run is
deterministic. Subscribers must treat what they receive as read-only, as they
would a decoded sample. Services answer `request` in the caller's thread, and
liveliness tokens are plain names. Time stamps come from the clock given
(the simulated clock in lockstep).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable

from .clock import WallClock
from .config import BusConfig
from .zenoh_bus import Inbox, topic_of


class LocalPublisher:
    """Publishes one message type, stamping `t_ns` (if unset) and `seq`, to the key's subscribers."""

    def __init__(self, bus: LocalBus, key: str):
        self._bus = bus
        self._receivers = bus._receivers[key]  # shared list: later subscribers are seen too
        self.key = key
        self.seq = 0

    def put(self, msg) -> None:
        self.seq += 1
        msg.seq = self.seq
        if not msg.t_ns:
            msg.t_ns = self._bus.clock_ns()
        for receive in self._receivers:
            receive(msg)

    def wait_for_subscriber(self, timeout_s: float) -> bool:
        return bool(self._receivers)

    def close(self) -> None:
        pass


class LocalBus:
    """Every node of one process on one bus; the same methods as cellbot.bus.zenoh_bus.Bus."""

    def __init__(self, config: BusConfig, node: str = "lockstep", *, clock_ns: Callable[[], int]):
        self.config = config
        self.node = node
        self.clock_ns = clock_ns
        # lockstep reads the time; it never waits (nodes' `step` is not called)
        self.clock = WallClock(clock_ns)
        self._receivers: defaultdict[str, list[Callable]] = defaultdict(list)
        self._services: dict[str, Callable[[bytes], bytes]] = {}
        self._tokens: set[str] = set()
        self._token_watchers: list[tuple[str, Callable[[str, bool], None]]] = []

    def key(self, topic: str) -> str:
        return self.config.key(topic)

    def publisher(self, msg_type: type, suffix: str = "") -> LocalPublisher:
        return LocalPublisher(self, self.key(topic_of(msg_type, suffix)))

    def subscribe(
        self,
        msg_type: type,
        *,
        suffix: str = "",
        newest_only: bool = False,
        depth: int = 256,
        callback: Callable | None = None,
    ) -> Inbox:
        """Messages of a typed topic in the returned Inbox (or handed to `callback` at once)."""
        inbox = Inbox(1 if newest_only else depth, self.clock)
        self._receivers[self.key(topic_of(msg_type, suffix))].append(callback or inbox.put)
        return inbox

    def serve(self, service: str, handler: Callable[[bytes], bytes]) -> None:
        self._services[self.key(f"svc/{service}")] = handler

    def request(self, service: str, payload: bytes = b"", timeout_s: float = 2.0) -> bytes | None:
        handler = self._services.get(self.key(f"svc/{service}"))
        return None if handler is None else handler(payload)

    def declare_alive(self) -> None:
        self.declare_token(f"alive/{self.node}")

    def watch_alive(self, callback: Callable[[str, bool], None]) -> None:
        self.watch_tokens("alive", callback)

    def declare_token(self, topic: str) -> None:
        key = self.key(topic)
        self._tokens.add(key)
        for prefix, callback in self._token_watchers:
            if key.startswith(prefix):
                callback(key[len(prefix) :], True)

    def watch_tokens(self, folder: str, callback: Callable[[str, bool], None]) -> None:
        """callback(name, alive) for every token `<folder>/<name>`, those declared already included."""
        prefix = self.key(f"{folder}/")
        self._token_watchers.append((prefix, callback))
        for key in sorted(self._tokens):
            if key.startswith(prefix):
                callback(key[len(prefix) :], True)

    def close(self) -> None:
        for prefix, callback in self._token_watchers:
            for key in sorted(self._tokens):
                if key.startswith(prefix):
                    callback(key[len(prefix) :], False)
        self._receivers.clear()
        self._services.clear()
        self._tokens.clear()
        self._token_watchers.clear()

    def __enter__(self) -> LocalBus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
