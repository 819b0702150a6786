"""SPEC.md agrees with the codec: generated tables fresh, worked example exact."""

import re

from cellbot import protocol as p
from cellbot.protocol import spec_tables

SPEC = spec_tables.SPEC_FILE.read_text()


def test_spec_tables_are_fresh():
    assert spec_tables.main(["--check"]) == 0


def test_worked_example_matches_codec():
    section = SPEC[SPEC.index("## 10. Worked example") : SPEC.index("## 11.")]
    wire = re.search(r"On the wire, with both delimiters:\n\n\s+([0-9A-F ]+)\n", section).group(1)
    msg = p.SetRolling(frequency_hz=2.5, heading_rad=0.75, amplitude=0.5)
    assert bytes.fromhex(wire) == p.encode(msg, seq=7)
    crc = re.search(r"= 0x([0-9A-F]{4})", section).group(1)
    assert int(crc, 16) == p.crc16(p.raw_frame(msg, 7)[:-2])


def test_spec_states_the_crc_and_hash():
    assert "0x29B1" in SPEC and f"0x{p.crc16(b'123456789'):04X}" == "0x29B1"
    assert f"`0x{p.DEFINITIONS_HASH:08X}`" in SPEC


def test_spec_gives_the_canonical_text_the_hash_is_computed_from():
    import zlib

    from cellbot.protocol.definition import DEFINITIONS

    example = re.search(r"starts `([^`]+)\.\.\.`", SPEC).group(1)
    assert DEFINITIONS.canonical_text.startswith(example)
    assert zlib.crc32(DEFINITIONS.canonical_text.encode("ascii")) == p.DEFINITIONS_HASH


def test_spec_names_every_error_class_the_vectors_use():
    import json

    from cellbot.protocol.make_vectors import VECTOR_FILE

    conformance = SPEC[SPEC.index("## 11. Conformance") : SPEC.index("## 12.")]
    used = {
        v["expect"]["error"] for v in json.loads(VECTOR_FILE.read_text())["vectors"] if not v["expect"]["ok"]
    }
    assert used and all(f"`{name}`" in conformance for name in used)
