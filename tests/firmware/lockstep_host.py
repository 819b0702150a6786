"""A minimal host for lockstep back ends: send messages, advance time, collect what comes back."""

from __future__ import annotations

import numpy as np

from cellbot import protocol as p

BYTE_TIME_S = 11 / 500_000  # simavr's UART model: 11 bit times per byte at the SPEC's 500000 baud


class LockstepHost:
    def __init__(self, backend):
        self.backend = backend
        self.decoder = p.StreamDecoder()
        self.seq = 0
        self.packets: list[p.Packet] = []
        self.errors: list[p.ProtocolError] = []
        self.times: list[np.ndarray] = []
        self.duties: list[np.ndarray] = []

    def send(self, msg: p.Message, *, check: bool = True) -> tuple[int, float]:
        """Write a message now; returns its seq and the time its last byte is in."""
        self.seq += 1
        frame = p.encode(msg, self.seq, check=check)
        self.backend.write(frame)
        return self.seq, self.backend.time_s + len(frame) * BYTE_TIME_S

    def advance(self, dt_s: float) -> None:
        t, d = self.backend.advance_to(self.backend.time_s + dt_s)
        self.times.append(t)
        self.duties.append(d)
        for item in self.decoder.feed(self.backend.read()):
            (self.packets if isinstance(item, p.Packet) else self.errors).append(item)

    def request(self, msg: p.Message, wait_s: float = 0.01, **kw) -> p.Message:
        """The first non-STATUS reply to `msg` within `wait_s`."""
        seq, _ = self.send(msg, **kw)
        start = len(self.packets)
        self.advance(wait_s)
        replies = [pk.message for pk in self.packets[start:] if not isinstance(pk.message, p.Status)]
        assert replies, f"no reply to {msg} within {wait_s} s"
        return replies[0]

    def statuses(self) -> list[p.Status]:
        return [pk.message for pk in self.packets if isinstance(pk.message, p.Status)]

    def duty_samples(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(self.times), np.concatenate(self.duties)
