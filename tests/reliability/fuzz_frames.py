"""Deterministic random and mutated coil-driver frames for the fuzz tests.

Three kinds, drawn from one numpy Generator so a seed fixes every byte:
- "mutated": a valid frame of a random message with one to four edits (bit flip,
  byte set, insert, delete, truncate, splice with another frame);
- "random": random bytes of random length (mostly not COBS at all);
- "refused": a well-formed frame (good COBS and CRC) that a receiver must NACK:
  wrong version, unknown id, wrong payload length, NaN/inf, a field outside
  messages.toml's limits, or a rolling frequency above the driver's f_max_hz.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from cobs import cobs

from cellbot import protocol as p
from cellbot.protocol.definition import DEFINITIONS

ALL_MESSAGES = DEFINITIONS.messages
# Driver-bound messages that do not change the driver's configuration (its limits stay the defaults).
COMMANDS = tuple(m for m in ALL_MESSAGES if m.direction == "host_to_driver" and m.name not in ("SET_CONFIG", "SAVE_CONFIG"))
DRIVER_F_MAX_HZ = 20.0  # the default configuration's f_max_hz (driver semantics)
_INT_RANGES = {"u8": (0, 255), "u16": (0, 65535), "u32": (0, 2**32 - 1), "i8": (-128, 127), "i16": (-32768, 32767),
               "i32": (-(2**31), 2**31 - 1)}  # fmt: skip


@dataclass(frozen=True)
class FuzzCase:
    kind: str  # "mutated" | "random" | "refused"
    data: bytes  # bytes on the wire (no delimiters: the caller frames each case)
    error: p.ErrorCode | None = None  # for "refused": the NACK it must get
    driver_limit: bool = False  # refused for the driver's configured limit only (the protocol allows it)
    seq: int | None = None  # for "refused": the seq its NACK answers


def random_message(rng: np.random.Generator, defs=ALL_MESSAGES) -> p.Message:
    """A message with every field inside its limits."""
    mdef = defs[rng.integers(len(defs))]
    kwargs = {}
    for f in mdef.fields:
        values = [_value(rng, f) for _ in range(f.count)]
        kwargs[f.name] = tuple(values) if f.count > 1 else values[0]
    msg = p.MESSAGE_CLASSES[mdef.id](**kwargs)
    if mdef.name == "SET_ROLLING":  # keep it within the default driver's limits too
        msg = p.SetRolling(frequency_hz=min(msg.frequency_hz, DRIVER_F_MAX_HZ), heading_rad=msg.heading_rad,
                           amplitude=msg.amplitude)  # fmt: skip
    return msg


def cobs_body(msg: p.Message, seq: int) -> bytes:
    """The frame between its delimiters."""
    return p.encode(msg, seq)[1:-1]


def fuzz_cases(seed: int, n: int, defs=ALL_MESSAGES) -> list[FuzzCase]:
    rng = np.random.default_rng(seed)
    kinds = rng.choice(["mutated", "random", "refused"], size=n, p=[0.6, 0.2, 0.2])
    return [_case(rng, kind, defs) for kind in kinds]


def _case(rng: np.random.Generator, kind: str, defs) -> FuzzCase:
    if kind == "random":
        return FuzzCase(kind, rng.integers(0, 256, size=int(rng.integers(1, 90)), dtype=np.uint8).tobytes())
    if kind == "refused":
        data, error, driver_limit, seq = _refused(rng, defs)
        return FuzzCase(kind, data, error, driver_limit, seq)
    data = bytearray(cobs_body(random_message(rng, defs), int(rng.integers(65536))))
    for _ in range(int(rng.integers(1, 5))):
        _mutate(rng, data, defs)
    return FuzzCase(kind, bytes(data))


def _mutate(rng: np.random.Generator, data: bytearray, defs) -> None:
    edit = int(rng.integers(6))
    i = int(rng.integers(len(data))) if data else 0
    if edit == 0 and data:
        data[i] ^= 1 << int(rng.integers(8))
    elif edit == 1 and data:
        data[i] = int(rng.integers(256))
    elif edit == 2:
        data.insert(i, int(rng.integers(256)))
    elif edit == 3 and len(data) > 1:
        del data[i]
    elif edit == 4:
        del data[int(rng.integers(len(data) + 1)) :]
    else:
        other = cobs_body(random_message(rng, defs), int(rng.integers(65536)))
        data[i:] = other[int(rng.integers(len(other))) :]


def _refused(rng: np.random.Generator, defs) -> tuple[bytes, p.ErrorCode, bool, int]:
    """A well-formed frame the receiver must NACK, the error it must give, whether only the driver's limit refuses it."""
    seq = int(rng.integers(65536))
    how = int(rng.integers(6))
    if how == 0:
        body = p.raw_frame(random_message(rng, defs), seq, version=int(rng.choice([0, 2, 255])))[:-2]
        error = p.ErrorCode.BAD_VERSION
    elif how == 1:
        unused = sorted(set(range(256)) - {m.id for m in ALL_MESSAGES})
        body = struct.pack("<BBH", p.PROTOCOL_VERSION, int(rng.choice(unused)), seq)
        error = p.ErrorCode.UNKNOWN_MESSAGE
    elif how == 2:
        mdef = defs[rng.integers(len(defs))]
        size = int(rng.choice([s for s in range(0, 40) if s != mdef.payload_size]))
        body = struct.pack("<BBH", p.PROTOCOL_VERSION, mdef.id, seq) + rng.bytes(size)
        error = p.ErrorCode.BAD_LENGTH
    else:
        values, error = _bad_rolling(rng, how)
        body = struct.pack("<BBH", p.PROTOCOL_VERSION, p.SetRolling.DEF.id, seq) + p.SetRolling.DEF.struct.pack(*values)
    raw = body + struct.pack("<H", p.crc16(body))
    return cobs.encode(raw), error, how == 5, seq


def _bad_rolling(rng: np.random.Generator, how: int) -> tuple[list[float], p.ErrorCode]:
    values = [float(rng.uniform(0, DRIVER_F_MAX_HZ)), float(rng.uniform(-6, 6)), float(rng.uniform(0, 1))]
    field = int(rng.integers(3))
    if how == 3:
        values[field] = float(rng.choice([np.nan, np.inf, -np.inf]))
        return values, p.ErrorCode.NOT_FINITE
    if how == 4:
        limits = p.SetRolling.DEF.fields[field]
        values[field] = float(limits.max + rng.uniform(0.01, 1e6)) if rng.random() < 0.5 else float(
            limits.min - rng.uniform(0.01, 1e6))  # fmt: skip
        return values, p.ErrorCode.OUT_OF_RANGE
    values[0] = float(rng.uniform(DRIVER_F_MAX_HZ + 0.01, 100.0))  # within the protocol, above the driver's f_max
    return values, p.ErrorCode.OUT_OF_RANGE


def _value(rng: np.random.Generator, f) -> float | int:
    if f.is_float:
        lo, hi = (f.min, f.max) if f.min is not None else (-1e6, 1e6)
        return float(np.float32(rng.uniform(lo, hi)))
    lo, hi = (int(f.min), int(f.max)) if f.min is not None else _INT_RANGES[f.type]
    return int(rng.integers(lo, hi + 1))
