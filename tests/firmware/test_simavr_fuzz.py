"""10,000 random and mutated frames into the real firmware's UART (simavr).

The firmware must keep every duty within its limits, never reset, count every
bad frame exactly as the host codec classifies it, answer every frame that
passed the CRC, and still answer HELLO afterwards.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest

from cellbot import protocol as p
from tests.firmware.lockstep_host import BYTE_TIME_S, LockstepHost

pytestmark = [pytest.mark.simavr, pytest.mark.slow]

N_FRAMES = 10_000
# every message but RESET, whose requested restart is not what "never resets" is about
HOST_IDS = [i for i, m in p.MESSAGE_CLASSES.items() if m.DEF.direction == "host_to_driver" and m is not p.Reset]
ALL_IDS = [i for i, m in p.MESSAGE_CLASSES.items() if m is not p.Reset]


def _valid_raw(rng: np.random.Generator) -> bytes:
    """Header + random payload of the right length + CRC (a valid frame, any field values)."""
    msg_id = int(rng.choice(HOST_IDS if rng.random() < 0.8 else ALL_IDS))
    size = p.MESSAGE_CLASSES[msg_id].DEF.payload_size
    payload = bytes(rng.integers(0, 256, size, dtype=np.uint8))
    if msg_id == p.SetRolling.DEF.id and rng.random() < 0.5:  # often a command the driver accepts
        payload = struct.pack("<fff", rng.uniform(0, 25), rng.uniform(-7, 7), rng.uniform(0, 1.1))
    version = 1 if rng.random() < 0.95 else int(rng.integers(0, 256))
    body = struct.pack("<BBH", version, msg_id, int(rng.integers(0, 65536))) + payload
    return body + struct.pack("<H", p.crc16(body))


def _mutate(rng: np.random.Generator, frame: bytearray) -> bytearray:
    kind = rng.integers(0, 5)
    i = int(rng.integers(0, len(frame)))
    if kind == 0:
        frame[i] ^= 1 << int(rng.integers(0, 8))
    elif kind == 1:
        frame[i] = int(rng.integers(0, 256))
    elif kind == 2:
        del frame[i]
    elif kind == 3:
        frame.insert(i, int(rng.integers(0, 256)))
    else:
        del frame[i:]
    return frame


def fuzz_frames(seed: int = 20240613, n: int = N_FRAMES) -> list[bytes]:
    """Wire chunks, each ending in a delimiter: garbage, valid frames, and mutated valid frames."""
    from cobs import cobs

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        r = rng.random()
        if r < 0.25:
            body = bytearray(rng.integers(0, 256, int(rng.integers(1, 100)), dtype=np.uint8))
        elif r < 0.45:
            body = bytearray(cobs.encode(_valid_raw(rng)))
        else:
            body = bytearray(cobs.encode(_valid_raw(rng)))
            for _ in range(int(rng.integers(1, 4))):
                if body:
                    body = _mutate(rng, body)
        out.append(b"\x00" + bytes(body) + b"\x00")
    return out


def expected_counts(chunks: list[bytes]) -> dict[str, int]:
    """What a SPEC receiver counts for this byte stream, by the host codec's classification."""
    counts = {"framing_errors": 0, "crc_errors": 0, "frames_ok": 0, "nackable": 0}
    decoder = p.StreamDecoder()
    for chunk in chunks:
        for item in decoder.feed(chunk):
            if isinstance(item, p.FramingError):
                counts["framing_errors"] += 1
            elif isinstance(item, p.CrcError):
                counts["crc_errors"] += 1
            else:
                counts["frames_ok"] += 1
                bad_direction = isinstance(item, p.Packet) and item.message.DEF.direction != "host_to_driver"
                counts["nackable"] += isinstance(item, p.ProtocolError) or bad_direction
    return counts


def test_random_and_mutated_frames(firmware):
    chunks = fuzz_frames()
    expected = expected_counts(chunks)
    assert min(expected.values()) > 500  # every kind of input is well represented
    host = LockstepHost(firmware)
    host.advance(0.01)
    for chunk in chunks:
        firmware.write(chunk)
        host.advance(len(chunk) * BYTE_TIME_S + 0.0025)  # line rate plus the slowest frame's processing
    host.advance(0.3)
    assert not host.errors, host.errors[:3]

    t, d = host.duty_samples()
    assert np.abs(d).max() <= 1.0

    statuses = host.statuses()
    uptimes = np.array([s.uptime_ms for s in statuses])
    assert (np.diff(uptimes) > 0).all(), "uptime went back: the firmware reset"
    assert all(s.fault != p.Fault.RESET for s in statuses)
    last = statuses[-1]
    assert (last.framing_errors, last.crc_errors, last.frames_ok) == (
        expected["framing_errors"], expected["crc_errors"], expected["frames_ok"])
    assert last.rejected >= expected["nackable"]
    replies = [pk for pk in host.packets if not isinstance(pk.message, p.Status)]
    assert len(replies) == last.frames_ok  # every frame past the CRC is answered, exactly once

    info = host.request(p.Hello())
    assert isinstance(info, p.Info) and info.definitions_hash == p.DEFINITIONS_HASH
