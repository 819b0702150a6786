"""The firmware's C header is generated from messages.toml and must not be stale."""

from __future__ import annotations

from cellbot.protocol import DEFINITIONS_HASH
from cellbot.protocol.generate_c import HEADER_PATH, main, render


def test_committed_header_is_what_the_generator_makes():
    assert HEADER_PATH.read_text() == render(), "run `python -m cellbot.protocol.generate_c`"


def test_header_carries_hash_ids_sizes_limits():
    text = render()
    assert f"#define CB_DEFINITIONS_HASH 0x{DEFINITIONS_HASH:08X}UL" in text
    assert "#define CB_MSG_SET_ROLLING 0x10" in text and "#define CB_SET_CONFIG_PAYLOAD_BYTES 43" in text
    assert "#define CB_SET_ROLLING_FREQUENCY_HZ_MAX (100.0f)" in text
    assert "#define CB_ERROR_NOT_FINITE 4" in text and "#define CB_STATE_FAULT 2" in text


def test_check_mode_fails_on_a_stale_header(tmp_path, capsys):
    stale = tmp_path / "protocol_messages.h"
    stale.write_text(render().replace("0x10", "0x11", 1))
    assert main(["--check", "--output", str(stale)]) == 1
    assert "is stale" in capsys.readouterr().err
    stale.write_text(render())
    assert main(["--check", "--output", str(stale)]) == 0
