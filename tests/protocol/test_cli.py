"""`cellbot protocol` decodes frames for people bringing up a driver."""

from cellbot.cli import main


def test_decode_prints_message_and_flags_bad_frames(capsys):
    good = "00 04 01 10 07 01 01 03 20 40 01 03 40 3F 01 01 04 3F CD 5E 00".split()
    assert main(["protocol", "decode", *good]) == 0
    assert "SetRolling(frequency_hz=2.5" in capsys.readouterr().out
    bad = good[:-2] + ["5F", "00"]
    assert main(["protocol", "decode", *bad]) == 1
    assert "CrcError" in capsys.readouterr().out


def test_decode_rejects_non_hex_with_one_line(capsys):
    assert main(["protocol", "decode", "zz"]) == 2
    assert "not hex" in capsys.readouterr().err


def test_info_names_hash(capsys):
    assert main(["protocol", "info"]) == 0
    assert '"definitions_hash": "0x' in capsys.readouterr().out


def test_the_same_commands_run_without_the_host(capsys):
    from cellbot.protocol.__main__ import main as protocol_main

    assert (
        protocol_main(["decode", "00", "04", "01", "10", "07", "01", "01", "03", "20", "40", "01", "03"]) == 1
    )
    assert "error: " in capsys.readouterr().out
    assert protocol_main(["decode", "zz"]) == 2
    assert "not hex" in capsys.readouterr().err
    assert protocol_main(["info"]) == 0
    assert '"definitions_hash": "0x' in capsys.readouterr().out
