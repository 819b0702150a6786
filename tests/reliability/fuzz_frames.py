"""Deterministic random and mutated coil-driver frames for the fuzz tests.

Three kinds, drawn from one random.Random (fast per draw) so a seed fixes every byte:
- "mutated": a valid frame of a random message with one to four edits (bit flip,
  byte set, insert, delete, truncate, splice with another frame);
- "random": random bytes of random length (mostly not COBS at all);
- "refused": a well-formed frame (good COBS and CRC) that a receiver must NACK:
  wrong version, unknown id, wrong payload length, NaN/inf, a field outside
  messages.toml's limits, or a rolling frequency above the driver's f_max_hz.
"""

from __future__ import annotations

import math
import random
import struct
from dataclasses import dataclass

from cobs import cobs

from cellbot import protocol as p
from cellbot.protocol.definition import DEFINITIONS

ALL_MESSAGES = DEFINITIONS.messages
# Driver-bound messages that do not change the driver's configuration (its limits stay the defaults) nor
# restart it (RESET: the bytes that follow its ACK are lost by design).
COMMANDS = tuple(
    m
    for m in ALL_MESSAGES
    if m.direction == "host_to_driver" and m.name not in ("SET_CONFIG", "SAVE_CONFIG", "RESET")
)
DRIVER_F_MAX_HZ = 20.0  # the default configuration's f_max_hz (driver semantics)
_INT_RANGES = {
    "u8": (0, 255),
    "u16": (0, 65535),
    "u32": (0, 2**32 - 1),
    "i8": (-128, 127),
    "i16": (-32768, 32767),
    "i32": (-(2**31), 2**31 - 1),
}


@dataclass(frozen=True)
class FuzzCase:
    kind: str  # "mutated" | "random" | "refused"
    data: bytes  # bytes on the wire (no delimiters: the caller frames each case)
    error: p.ErrorCode | None = None  # for "refused": the NACK it must get
    driver_limit: bool = False  # refused for the driver's configured limit only (the protocol allows it)
    seq: int | None = None  # for "refused": the seq its NACK answers


def random_message(rng: random.Random, defs=ALL_MESSAGES) -> p.Message:
    """A message with every field inside its limits."""
    mdef = rng.choice(defs)
    kwargs = {}
    for f in mdef.fields:
        values = [_value(rng, f) for _ in range(f.count)]
        kwargs[f.name] = tuple(values) if f.count > 1 else values[0]
    msg = p.MESSAGE_CLASSES[mdef.id](**kwargs)
    if mdef.name == "SET_ROLLING":  # keep it within the default driver's limits too
        msg = p.SetRolling(
            frequency_hz=min(msg.frequency_hz, DRIVER_F_MAX_HZ),
            heading_rad=msg.heading_rad,
            amplitude=msg.amplitude,
        )
    return msg


def cobs_body(msg: p.Message, seq: int) -> bytes:
    """The frame between its delimiters."""
    return p.encode(msg, seq)[1:-1]


def fuzz_cases(seed: int, n: int, defs=ALL_MESSAGES) -> list[FuzzCase]:
    rng = random.Random(seed)
    kinds = rng.choices(["mutated", "random", "refused"], weights=[0.6, 0.2, 0.2], k=n)
    return [_case(rng, kind, defs) for kind in kinds]


def _case(rng: random.Random, kind: str, defs) -> FuzzCase:
    if kind == "random":
        return FuzzCase(kind, rng.randbytes(rng.randrange(1, 90)))
    if kind == "refused":
        data, error, driver_limit, seq = _refused(rng, defs)
        return FuzzCase(kind, data, error, driver_limit, seq)
    data = bytearray(cobs_body(random_message(rng, defs), rng.randrange(65536)))
    for _ in range(rng.randrange(1, 5)):
        _mutate(rng, data, defs)
    return FuzzCase(kind, bytes(data))


def _mutate(rng: random.Random, data: bytearray, defs) -> None:
    edit = rng.randrange(6)
    i = rng.randrange(len(data)) if data else 0
    if edit == 0 and data:
        data[i] ^= 1 << rng.randrange(8)
    elif edit == 1 and data:
        data[i] = rng.randrange(256)
    elif edit == 2:
        data.insert(i, rng.randrange(256))
    elif edit == 3 and len(data) > 1:
        del data[i]
    elif edit == 4:
        del data[rng.randrange(len(data) + 1) :]
    else:
        other = cobs_body(random_message(rng, defs), rng.randrange(65536))
        data[i:] = other[rng.randrange(len(other)) :]


def _refused(rng: random.Random, defs) -> tuple[bytes, p.ErrorCode, bool, int]:
    """A well-formed frame the receiver must NACK, the error it must give, whether only the driver's limit refuses it."""
    seq = rng.randrange(65536)
    how = rng.randrange(6)
    if how == 0:
        body = p.raw_frame(random_message(rng, defs), seq, version=rng.choice([0, 2, 255]))[:-2]
        error = p.ErrorCode.BAD_VERSION
    elif how == 1:
        unused = sorted(set(range(256)) - {m.id for m in ALL_MESSAGES})
        body = struct.pack("<BBH", p.PROTOCOL_VERSION, rng.choice(unused), seq)
        error = p.ErrorCode.UNKNOWN_MESSAGE
    elif how == 2:
        mdef = rng.choice(defs)
        size = rng.choice([s for s in range(0, 40) if s != mdef.payload_size])
        body = struct.pack("<BBH", p.PROTOCOL_VERSION, mdef.id, seq) + rng.randbytes(size)
        error = p.ErrorCode.BAD_LENGTH
    else:
        values, error = _bad_rolling(rng, how)
        body = struct.pack(
            "<BBH", p.PROTOCOL_VERSION, p.SetRolling.DEF.id, seq
        ) + p.SetRolling.DEF.struct.pack(*values)
    raw = body + struct.pack("<H", p.crc16(body))
    return cobs.encode(raw), error, how == 5, seq


def _bad_rolling(rng: random.Random, how: int) -> tuple[list[float], p.ErrorCode]:
    values = [rng.uniform(0, DRIVER_F_MAX_HZ), rng.uniform(-6, 6), rng.uniform(0, 1)]
    field = rng.randrange(3)
    if how == 3:
        values[field] = rng.choice([math.nan, math.inf, -math.inf])
        return values, p.ErrorCode.NOT_FINITE
    if how == 4:
        limits = p.SetRolling.DEF.fields[field]
        values[field] = (
            limits.max + rng.uniform(0.01, 1e6) if rng.random() < 0.5 else limits.min - rng.uniform(0.01, 1e6)
        )
        return values, p.ErrorCode.OUT_OF_RANGE
    values[0] = rng.uniform(DRIVER_F_MAX_HZ + 0.01, 100.0)  # within the protocol, above the driver's f_max
    return values, p.ErrorCode.OUT_OF_RANGE


def _value(rng: random.Random, f) -> float | int:
    if f.is_float:
        lo, hi = (f.min, f.max) if f.min is not None else (-1e6, 1e6)
        return struct.unpack("<f", struct.pack("<f", rng.uniform(lo, hi)))[0]  # as a f32 field holds it
    lo, hi = (int(f.min), int(f.max)) if f.min is not None else _INT_RANGES[f.type]
    return rng.randint(lo, hi)
