"""`cellbot protocol` (or `python -m cellbot.protocol` without the host): inspect frames and definitions.

For bringing up a coil driver.
"""

from __future__ import annotations

import argparse
import json

from . import codec as p
from .definition import DEFINITIONS


def register(sub) -> None:
    add_commands(sub.add_parser("protocol", help="decode frames, show the protocol definitions"))


def add_commands(parser: argparse.ArgumentParser) -> None:
    """The `decode` and `info` subcommands, under the host's `cellbot protocol` or on their own."""
    cmds = parser.add_subparsers(dest="protocol_command", required=True)
    decode = cmds.add_parser("decode", help="decode wire bytes given as hex (spaces allowed)")
    decode.add_argument("hex", nargs="+", help="bytes as hex, e.g. '00 04 01 10 07 ... 00'")
    decode.set_defaults(func=_decode)
    info = cmds.add_parser("info", help="protocol version, definitions hash, frame limits")
    info.set_defaults(func=_info)


def _decode(args) -> int:
    try:
        data = bytes.fromhex("".join(args.hex))
    except ValueError as exc:
        raise p.ProtocolError(
            f"not hex: {exc}; give the frame's bytes as hex, e.g. '00 04 01 10 07'"
        ) from None
    if not data.endswith(b"\x00"):
        data += b"\x00"
    bad = 0
    for item in p.StreamDecoder().feed(data):
        if isinstance(item, p.Packet):
            print(f"seq {item.seq}: {item.message}")
        else:
            bad += 1
            code = "no reply" if item.error is None else f"NACK {item.error.name}"
            print(f"error: {type(item).__name__}: {item} ({code})")
    return 1 if bad else 0


def _info(args) -> int:
    print(
        json.dumps(
            {
                "protocol_version": p.PROTOCOL_VERSION,
                "definitions_hash": f"0x{p.DEFINITIONS_HASH:08X}",
                "definitions_text": DEFINITIONS.canonical_text,  # SPEC 9: what the hash is the CRC-32 of
                "max_payload_bytes": p.MAX_PAYLOAD_BYTES,
                "max_frame_bytes": p.MAX_FRAME_BYTES,
                "messages": {cls.DEF.name: f"0x{cls.DEF.id:02X}" for cls in p.MESSAGE_CLASSES.values()},
            },
            indent=1,
        )
    )
    return 0
