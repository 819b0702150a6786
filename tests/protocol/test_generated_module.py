"""The static message module (protocol/messages.py) is generated from messages.toml and must not be stale."""

from __future__ import annotations

import dataclasses

from cellbot import protocol as p
from cellbot.protocol.definition import DEFINITIONS
from cellbot.protocol.generate_py import MODULE_PATH, main, render


def test_committed_module_is_what_the_generator_makes():
    assert MODULE_PATH.read_text() == render(), "run `python -m cellbot.protocol.generate_py`"


def test_check_mode_fails_on_a_stale_module(tmp_path, capsys):
    stale = tmp_path / "messages.py"
    stale.write_text(render().replace("0x10", "0x11", 1))
    assert main(["--check", "--output", str(stale)]) == 1
    assert "is stale" in capsys.readouterr().err
    stale.write_text(render())
    assert main(["--check", "--output", str(stale)]) == 0


def test_every_message_has_a_class_whose_fields_are_its_definition():
    for mdef in DEFINITIONS.messages:
        cls = p.MESSAGE_CLASSES[mdef.id]
        assert cls.DEF == mdef
        assert [f.name for f in dataclasses.fields(cls)] == [f.name for f in mdef.fields]


def test_enums_are_the_definitions():
    assert {e.name: e.value for e in p.ErrorCode} == DEFINITIONS.enums["error"]
    assert {e.name: e.value for e in p.State} == DEFINITIONS.enums["state"]
    assert {e.name: e.value for e in p.Fault} == DEFINITIONS.enums["fault"]
    assert {e.name: e.value for e in p.Capability} == DEFINITIONS.enums["capability"]
    assert p.DEFAULT_CONFIG == p.SetConfig(**DEFINITIONS.default_config)
