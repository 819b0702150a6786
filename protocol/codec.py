"""Host-side codec of the coil-driver protocol; the message classes are generated (messages.py).

A frame on the wire is COBS(header + payload + CRC) between two 0x00 bytes (the
leading one ends any line noise before it, so the frame survives it).
`encode` makes one; `decode_frame` checks and parses one (without delimiter);
`StreamDecoder` takes arbitrary byte chunks and resynchronises after garbage.
Every failure is a `ProtocolError` subclass whose `error` is the NACK code the
receiver answers with (or None when no answer is due: the frame is not
trustworthy enough to know whom to answer).
"""

from __future__ import annotations

import binascii
import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from cobs import cobs

from . import messages
from .definition import DEFINITIONS, Message, MessageDef
from .messages import *  # noqa: F403  (the generated enums and message classes are part of the codec's API)
from .messages import MESSAGE_CLASSES, ErrorCode

PROTOCOL_VERSION = DEFINITIONS.version
DEFINITIONS_HASH = DEFINITIONS.hash
MAX_PAYLOAD_BYTES = DEFINITIONS.max_payload_bytes
MAX_FRAME_BYTES = DEFINITIONS.max_encoded_frame_bytes
_HEADER = struct.Struct("<BBH")
_CRC = struct.Struct("<H")


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0 (check 0x29B1).

    The standard library's crc_hqx is this CRC in C (0.1 us per frame against
    ~12 us for a Python table); the tests cross-check it with the `crc` package.
    """
    return binascii.crc_hqx(data, 0xFFFF)


# ---- errors -------------------------------------------------------------------


class ProtocolError(Exception):
    """A frame that cannot be accepted. `error` is the NACK code, None for no reply."""

    error: ErrorCode | None = None

    def __init__(self, message: str, seq: int | None = None, msg_id: int | None = None):
        super().__init__(message)
        self.seq = seq
        self.msg_id = msg_id


class FramingError(ProtocolError):
    """COBS decoding failed, or the frame is shorter than a header and CRC."""


class FrameTooLong(FramingError):
    """More bytes than the longest valid frame arrived before a delimiter."""


class CrcError(ProtocolError):
    """The CRC does not match: the frame is corrupt."""


class BadVersion(ProtocolError):
    error = ErrorCode.BAD_VERSION


class UnknownMessage(ProtocolError):
    error = ErrorCode.UNKNOWN_MESSAGE


class BadLength(ProtocolError):
    error = ErrorCode.BAD_LENGTH


class NotFinite(ProtocolError):
    error = ErrorCode.NOT_FINITE


class OutOfRange(ProtocolError):
    error = ErrorCode.OUT_OF_RANGE


__all__ = [
    "Packet",
    "encode",
    "decode_frame",
    "StreamDecoder",
    "validate",
    "crc16",
    "ProtocolError",
    "PROTOCOL_VERSION",
    "DEFINITIONS_HASH",
    "MAX_FRAME_BYTES",
    "MAX_PAYLOAD_BYTES",
    "raw_frame",
    "message_class",
    "Message",
    "FramingError",
    "FrameTooLong",
    "CrcError",
    "BadVersion",
    "UnknownMessage",
    "BadLength",
    "NotFinite",
    "OutOfRange",
]
__all__.extend(messages.__all__)


def message_class(name: str) -> type[Message]:
    """The class of a message by its messages.toml name, e.g. "SET_ROLLING" -> SetRolling."""
    return MESSAGE_CLASSES[DEFINITIONS.by_name[name].id]


@dataclass(frozen=True)
class Packet:
    """A decoded frame: the sender's sequence number and the message."""

    seq: int
    message: Message


# ---- encode / decode ------------------------------------------------------------


def validate(msg: Message, seq: int | None = None) -> None:
    """Raise NotFinite / OutOfRange if a field breaks the definition's limits.

    Every float is checked for NaN/infinity before any range check (SPEC section 4,
    checks 6 then 7), so the error does not depend on the order of the fields.
    """
    _check_values(msg.DEF, msg.values(), seq)


def _check_values(mdef: MessageDef, values, seq: int | None) -> None:
    """validate's checks on the wire values (in wire order) of a message of `mdef`."""
    checked = tuple(zip(mdef.wire_fields, values))
    for f, v in checked:
        if f.type == "f32" and not math.isfinite(v):
            raise NotFinite(f"{mdef.name}.{f.name} is {v}, must be finite", seq, mdef.id)
    for f, v in checked:
        if f.min is not None and not (f.min <= v <= f.max):
            raise OutOfRange(f"{mdef.name}.{f.name} = {v} outside [{f.min}, {f.max}]", seq, mdef.id)


def raw_frame(msg: Message, seq: int, version: int = PROTOCOL_VERSION) -> bytes:
    """Header + payload + CRC, before COBS (used by the vectors and the SPEC example)."""
    body = _HEADER.pack(version, msg.DEF.id, seq & 0xFFFF) + msg.DEF.struct.pack(*msg.values())
    return body + _CRC.pack(crc16(body))


def encode(msg: Message, seq: int, *, check: bool = True) -> bytes:
    """The complete wire frame (0x00 + COBS + 0x00). `check` refuses out-of-limit values."""
    if check:
        validate(msg, seq)
    return b"\x00" + cobs.encode(raw_frame(msg, seq)) + b"\x00"


def _parse(mdef: MessageDef, values: tuple) -> Message:
    kwargs: dict[str, Any] = {}
    start = 0
    for f in mdef.fields:
        kwargs[f.name] = values[start : start + f.count] if f.count > 1 else values[start]
        start += f.count
    return MESSAGE_CLASSES[mdef.id](**kwargs)


def decode_frame(frame: bytes, *, check: bool = True) -> Packet:
    """Decode one frame (COBS bytes, no delimiter). Checks in the order SPEC.md gives."""
    if len(frame) > MAX_FRAME_BYTES:
        raise FrameTooLong(f"frame of {len(frame)} bytes exceeds {MAX_FRAME_BYTES}")
    try:
        raw = cobs.decode(bytes(frame))
    except cobs.DecodeError as exc:
        raise FramingError(f"bad COBS encoding ({exc})") from None
    if len(raw) < _HEADER.size + _CRC.size:
        raise FramingError(f"frame of {len(raw)} bytes is shorter than header + CRC")
    body, (got_crc,) = raw[:-2], _CRC.unpack(raw[-2:])
    if crc16(body) != got_crc:
        raise CrcError(f"CRC mismatch: frame says 0x{got_crc:04X}, computed 0x{crc16(body):04X}")
    version, msg_id, seq = _HEADER.unpack(body[: _HEADER.size])
    payload = body[_HEADER.size :]
    if version != PROTOCOL_VERSION:
        raise BadVersion(f"protocol version {version}, this side speaks {PROTOCOL_VERSION}", seq, msg_id)
    mdef = DEFINITIONS.by_id.get(msg_id)
    if mdef is None:
        raise UnknownMessage(f"unknown message id 0x{msg_id:02X}", seq, msg_id)
    if len(payload) != mdef.payload_size:
        raise BadLength(
            f"{mdef.name} payload is {len(payload)} bytes, expected {mdef.payload_size}", seq, msg_id
        )
    values = mdef.struct.unpack(payload)
    if check:
        _check_values(mdef, values, seq)
    return Packet(seq, _parse(mdef, values))


class StreamDecoder:
    """Splits a byte stream at 0x00 delimiters and decodes each frame.

    `feed` never raises: it returns, in order, a Packet for every good frame and a
    ProtocolError for every bad one, and drops bytes of an overlong frame until
    the next delimiter (resynchronisation).
    """

    def __init__(self, *, check: bool = True):
        self._buf = bytearray()
        self._overflow = False
        self._check = check

    def feed(self, data: bytes) -> list[Packet | ProtocolError]:
        out: list[Packet | ProtocolError] = []
        for chunk_end, piece in _split_keep(data):
            if self._overflow:
                if chunk_end:
                    self._overflow = False
                continue
            self._buf += piece
            if len(self._buf) > MAX_FRAME_BYTES:
                out.append(FrameTooLong(f"no delimiter within {MAX_FRAME_BYTES} bytes; resynchronising"))
                self._buf.clear()
                self._overflow = not chunk_end
                continue
            if chunk_end:
                frame, self._buf = bytes(self._buf), bytearray()
                if frame:  # empty frames (repeated delimiters) are idle fill, not errors
                    try:
                        out.append(decode_frame(frame, check=self._check))
                    except ProtocolError as exc:
                        out.append(exc)
        return out


def _split_keep(data: bytes) -> Iterator[tuple[bool, bytes]]:
    """Yield (ends_with_delimiter, bytes_before_it) pieces of a chunk."""
    parts = bytes(data).split(b"\x00")
    for i, part in enumerate(parts):
        yield i < len(parts) - 1, part
