"""Rig files: defaults, and one-line errors naming file, field and fix."""

import pytest

from cellbot.rig import DEFAULT_RIG, RIGS_DIR, SettingsError, load_rig


def test_default_rig_loads_with_bus_keyed_by_rig_name():
    rig = load_rig()
    assert rig.simulated and rig.name == "sim" and rig.bus.key("state") == "cellbot/sim/state"
    assert rig.control.horizon == 4 and rig.control.gamma == 0.85 and rig.source == str(DEFAULT_RIG)


def test_lab_example_loads():
    rig = load_rig(RIGS_DIR / "lab-example.toml")
    assert not rig.simulated and rig.serial.port == "/dev/ttyACM0"


@pytest.mark.parametrize(
    "text, match",
    [
        ("name = 'x'\n[control]\nhorizn = 4\n", r"x\.toml: control: unknown key\(s\) horizn"),
        ("name = 'x'\n[control]\nhorizon = 'four'\n", r"control\.horizon: expected int"),
        ("name = 'x'\n[control]\ngamma = 1.5\n", r"control: gamma = 1.5 is above 1.0"),
        ("name = 'x'\n[safety]\non_vision_lost = 'panic'\n", r"on_vision_lost: 'panic' is not one of"),
        ("name = 'x' [", r"not valid TOML"),
        ("name = 'a b'\n", r"name may hold"),
        ("name = 'x'\nsimulated = false\n[supervisor]\nclock = 'simulated'\n", r"needs a simulated rig"),
    ],
)
def test_bad_rig_files_name_file_and_field(tmp_path, text, match):
    path = tmp_path / "x.toml"
    path.write_text(text)
    with pytest.raises(SettingsError, match=match):
        load_rig(path)


def test_missing_rig_file(tmp_path):
    with pytest.raises(SettingsError, match="no such file"):
        load_rig(tmp_path / "nope.toml")
