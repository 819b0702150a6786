"""Writes protocol/vectors/vectors.json: golden frames, valid and malformed.

The file is committed; tests check that this script still reproduces it byte for
byte (`python -m cellbot.protocol.make_vectors --check`), so a codec change that
alters the wire format cannot slip through. Other implementations test against
the JSON alone.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
from pathlib import Path
from typing import Any

from cobs import cobs

from . import codec as p
from . import synthesis
from .definition import DEFINITIONS

VECTOR_FILE = Path(__file__).with_name("vectors") / "vectors.json"

DEFAULT_CONFIG = DEFINITIONS.default_config

# One representative instance of every message (values exactly representable in f32).
EXAMPLES: dict[str, dict] = {
    "HELLO": {},
    "SET_ROLLING": dict(frequency_hz=2.5, heading_rad=0.75, amplitude=0.5),
    "SET_STATIC": dict(bx=0.25, by=-0.5, bz=1.0),
    "STOP": {},
    "HEARTBEAT": {},
    "RESET": {},
    "GET_CONFIG": {},
    "SET_CONFIG": DEFAULT_CONFIG,
    "SAVE_CONFIG": {},
    "GET_FIELD_SAMPLE": {},
    "INFO": dict(
        protocol_version=1,
        firmware_major=0,
        firmware_minor=1,
        firmware_patch=0,
        definitions_hash=p.DEFINITIONS_HASH,
        rig_id=0,
        capabilities=63,
        coil_count=6,
        f_max_hz=20.0,
        amplitude_max=1.0,
        watchdog_timeout_ms=500,
        telemetry_period_ms=100,
        synthesis_rate_hz=8000,
    ),
    "CONFIG": DEFAULT_CONFIG,
    "ACK": dict(ack_seq=41, ack_msg_id=0x10),
    "NACK": dict(ack_seq=42, ack_msg_id=0x10, error=int(p.ErrorCode.OUT_OF_RANGE)),
    "STATUS": dict(
        state=1,
        fault=0,
        last_seq=41,
        uptime_ms=123456,
        frequency_hz=2.5,
        heading_rad=0.75,
        amplitude=0.5,
        frames_ok=1000,
        crc_errors=2,
        framing_errors=3,
        rejected=4,
        watchdog_trips=1,
        isr_load_permille=112,
        replies_dropped=0,
    ),
    "FIELD_SAMPLE": dict(
        tick=80000,
        phase=0x40000000,
        watchdog_trip_tick=0,
        driven_coils=0x3F,
        duty=(0.25, -0.25, 0.5, -0.5, 0.0, -0.0),
    ),
}

SYNTHESIS_RATE_HZ = 8000  # the reference firmware's R (SPEC 7.3)
# Synthesis golden vectors: from reset (accumulator 0), one command, then `ticks` ticks (SPEC 7.6).
SYNTHESIS_CASES: list[tuple[str, dict[str, Any], dict[str, float], int]] = [
    ("default_one_tick", {}, dict(frequency_hz=2.5, heading_rad=0.75, amplitude=0.5), 1),
    ("default_quarter_turn", {}, dict(frequency_hz=2.5, heading_rad=0.75, amplitude=0.5), 800),
    ("default_long", {}, dict(frequency_hz=2.5, heading_rad=0.75, amplitude=0.5), 12345),
    ("chirality_minus", {"chirality": -1}, dict(frequency_hz=7.0, heading_rad=-2.0, amplitude=0.8), 3001),
    (
        "gains_signs_and_a_disabled_coil",
        {"coil_gain": (0.5, 0.75, 1.0, 0.25, 0.875, 0.625), "coil_sign": (-1, 1, 0, -1, 1, 1)},
        dict(frequency_hz=3.25, heading_rad=1.25, amplitude=1.0),
        2222,
    ),
    (
        "f_max_100_wraps",
        {"f_max_hz": 100.0},
        dict(frequency_hz=100.0, heading_rad=3.0, amplitude=0.375),
        59999,
    ),
    ("slow_heading_pi", {}, dict(frequency_hz=0.125, heading_rad=3.140625, amplitude=0.625), 40000),
]


def _fields(msg: p.Message) -> dict:
    return {f.name: (list(v) if isinstance(v := getattr(msg, f.name), tuple) else v) for f in msg.DEF.fields}


def _valid(name: str, seq: int) -> dict:
    msg = p.message_class(name)(**EXAMPLES[name])
    return {
        "name": f"valid_{name.lower()}",
        "frame_hex": p.encode(msg, seq).hex(),
        "expect": {"ok": True, "message": name, "seq": seq, "fields": _fields(msg)},
    }


def _wire(raw: bytes) -> str:
    return (b"\x00" + cobs.encode(raw) + b"\x00").hex()


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack("<H", p.crc16(body))


def _bad(name: str, frame: bytes | str, error: type[p.ProtocolError], why: str) -> dict:
    hexed = frame if isinstance(frame, str) else frame.hex()
    nack = None if error.error is None else int(error.error)
    return {
        "name": name,
        "why": why,
        "frame_hex": hexed,
        "expect": {"ok": False, "error": error.__name__, "nack": nack},
    }


def _malformed() -> list[dict]:
    rolling = p.SetRolling(**EXAMPLES["SET_ROLLING"])
    good_raw = p.raw_frame(rolling, 7)
    header = struct.Struct("<BBH")
    roll_id = rolling.DEF.id
    flipped = bytearray(good_raw)
    flipped[5] ^= 0x01
    too_long = bytes(range(1, 255)) * 2
    return [
        _bad(
            "bad_crc", _wire(bytes(flipped)), p.CrcError, "one payload bit flipped after the CRC was computed"
        ),
        _bad(
            "truncated", _wire(good_raw[:-3]), p.CrcError, "last three bytes missing: CRC no longer matches"
        ),
        _bad("too_short", _wire(b"\x01\x10\x07"), p.FramingError, "three bytes: shorter than header + CRC"),
        _bad(
            "bad_cobs",
            "0005010203" + "00",
            p.FramingError,
            "COBS code byte promises more bytes than the frame has",
        ),
        _bad(
            "oversize",
            _wire(too_long[: DEFINITIONS.max_raw_frame_bytes + 10]),
            p.FrameTooLong,
            "longer than the longest valid frame",
        ),
        _bad(
            "wrong_version",
            _wire(_with_crc(header.pack(2, roll_id, 7) + good_raw[4:-2])),
            p.BadVersion,
            "protocol version 2 in the header",
        ),
        _bad(
            "unknown_id",
            _wire(_with_crc(header.pack(1, 0x7F, 7))),
            p.UnknownMessage,
            "message id 0x7F is not defined",
        ),
        _bad(
            "bad_length",
            _wire(_with_crc(header.pack(1, roll_id, 7) + good_raw[4:-6])),
            p.BadLength,
            "SET_ROLLING with 8 payload bytes instead of 12",
        ),
        _bad(
            "nan_frequency",
            _wire(_with_crc(header.pack(1, roll_id, 7) + struct.pack("<3f", math.nan, 0.0, 0.5))),
            p.NotFinite,
            "frequency_hz is NaN",
        ),
        _bad(
            "inf_heading",
            _wire(_with_crc(header.pack(1, roll_id, 7) + struct.pack("<3f", 1.0, math.inf, 0.5))),
            p.NotFinite,
            "heading_rad is +infinity",
        ),
        _bad(
            "frequency_out_of_range",
            _wire(_with_crc(header.pack(1, roll_id, 7) + struct.pack("<3f", 150.0, 0.0, 0.5))),
            p.OutOfRange,
            "frequency_hz 150 above the message limit 100",
        ),
        _bad(
            "amplitude_out_of_range",
            _wire(_with_crc(header.pack(1, roll_id, 7) + struct.pack("<3f", 1.0, 0.0, 1.5))),
            p.OutOfRange,
            "amplitude 1.5 above 1",
        ),
        _bad(
            "negative_frequency",
            _wire(_with_crc(header.pack(1, roll_id, 7) + struct.pack("<3f", -1.0, 0.0, 0.5))),
            p.OutOfRange,
            "frequency_hz below 0",
        ),
    ]


def _synthesis(name: str, changes: dict, command: dict, ticks: int) -> dict:
    config = DEFAULT_CONFIG | changes
    cfg = p.SetConfig(**config)
    increment = synthesis.phase_increment(command["frequency_hz"], SYNTHESIS_RATE_HZ)
    phase = synthesis.phase_after(0, increment, ticks)
    duty = synthesis.rolling_duties(cfg, phase, command["heading_rad"], command["amplitude"])
    return {
        "name": name,
        "config": _fields(cfg),
        "command": {"message": "SET_ROLLING", **command},
        "synthesis_rate_hz": SYNTHESIS_RATE_HZ,
        "start_phase": 0,
        "ticks": ticks,
        "expect": {
            "phase_increment": increment,
            "phase": phase,
            "duty": [round(float(d), 9) for d in duty],
            "duty_tolerance": synthesis.DUTY_TOLERANCE,
        },
    }


def build() -> dict:
    valid = [_valid(m.name, seq) for seq, m in enumerate(DEFINITIONS.messages, start=1)]
    return {
        "format": "cellbot-protocol-vectors",
        "format_version": 1,
        "protocol_version": p.PROTOCOL_VERSION,
        "definitions_hash": p.DEFINITIONS_HASH,
        "crc_check": {"input_ascii": "123456789", "crc16": p.crc16(b"123456789")},
        "vectors": valid + _malformed(),
        "synthesis": [_synthesis(*case) for case in SYNTHESIS_CASES],
    }


def render() -> str:
    return json.dumps(build(), indent=1) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="fail if the committed file is stale")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        if not VECTOR_FILE.exists() or VECTOR_FILE.read_text() != text:
            print(f"{VECTOR_FILE} is stale: run python -m cellbot.protocol.make_vectors", file=sys.stderr)
            return 1
        return 0
    VECTOR_FILE.parent.mkdir(exist_ok=True)
    VECTOR_FILE.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
