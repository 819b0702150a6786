"""A driver built from other message definitions is refused at the handshake (SPEC section 9).

Frames carry no per-message definition check, so these changes, which pass every check of a single
frame, must be caught by INFO.definitions_hash; each edit below is one a lab could make to its copy of
messages.toml.
"""

from __future__ import annotations

import struct
from dataclasses import replace

import pytest
from cobs import cobs

from cellbot import protocol as p
from cellbot.link.session import DriverSession, Refused
from cellbot.protocol.definition import DEFINITION_FILE, load
from cellbot.sim.emulator import FirmwareEmulator

ROLLING_FIELDS = (
    '  { name = "frequency_hz", type = "f32", min = 0.0, max = 100.0, units = "Hz" },\n'
    '  { name = "heading_rad", type = "f32", min = -6.5, max = 6.5, units = "rad" },\n'
)
EDITS = {
    "fields swapped": (
        ROLLING_FIELDS,
        '  { name = "heading_rad", type = "f32", min = -6.5, max = 6.5, units = "rad" },\n'
        '  { name = "frequency_hz", type = "f32", min = 0.0, max = 100.0, units = "Hz" },\n',
    ),
    "limit changed": (
        'max = 100.0, units = "Hz" },\n  { name = "heading_rad"',
        'max = 50.0, units = "Hz" },\n  { name = "heading_rad"',
    ),
    "field renamed": ('{ name = "heading_rad"', '{ name = "direction_rad"'),
    "type changed, same size": (
        '{ name = "ack_seq", type = "u16" },\n  { name = "ack_msg_id"',
        '{ name = "ack_seq", type = "i16" },\n  { name = "ack_msg_id"',
    ),
}


def _definitions(tmp_path, edit):
    old, new = EDITS[edit]
    text = DEFINITION_FILE.read_text()
    assert old in text, f"messages.toml changed: update the edit {edit!r}"
    path = tmp_path / "messages.toml"
    path.write_text(text.replace(old, new, 1))
    return load(path)


@pytest.mark.parametrize("edit", EDITS)
def test_a_driver_with_other_definitions_is_refused(tmp_path, edit):
    theirs = _definitions(tmp_path, edit)
    assert theirs.hash != p.DEFINITIONS_HASH
    session = DriverSession()
    session.open(0.0)
    info = replace(FirmwareEmulator()._info(), definitions_hash=theirs.hash)
    _, events = session.receive(p.encode(info, seq=0), 0.01)
    refused = [e for e in events if isinstance(e, Refused)]
    assert refused and "definitions hash" in refused[0].reason and session.state == "refused"
    assert session.send(p.SetRolling(frequency_hz=2.5, heading_rad=0.75, amplitude=0.5), 0.02) == b""


def test_frames_alone_do_not_reveal_the_mismatch(tmp_path):
    """Why the hash is needed: their SET_ROLLING (heading 0.75 rad, 2.5 Hz) passes all of our frame checks."""
    theirs = _definitions(tmp_path, "fields swapped").by_name["SET_ROLLING"]
    body = struct.pack("<BBH", p.PROTOCOL_VERSION, theirs.id, 7) + theirs.struct.pack(0.75, 2.5, 0.5)
    frame = cobs.encode(body + struct.pack("<H", p.crc16(body)))
    packet = p.decode_frame(frame)
    assert packet.message == p.SetRolling(frequency_hz=0.75, heading_rad=2.5, amplitude=0.5)
