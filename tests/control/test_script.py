"""Command scripts: circular training and script files (cellbot.control.script)."""

import math

import pytest

from cellbot.control.script import CommandScript


def test_circular_training_sweeps_every_frequency_and_heading():
    script = CommandScript.circular(f_max_hz=5.0, amplitude=0.9, step_s=0.1)
    assert len(script.steps) == 5 * 3 * 160 and script.duration_s == pytest.approx(240.0)
    assert script.at(0.0).frequency_hz == 1.0 and script.at(0.05).heading_rad == 0.0
    assert script.at(0.15).heading_rad == pytest.approx(2 * math.pi / 160)
    assert script.at(239.95).frequency_hz == 5.0 and script.at(240.01) is None


def test_circular_training_sweeps_alternate_in_direction():
    script = CommandScript.circular(f_max_hz=2.0, amplitude=1.0, step_s=0.1, steps_per_sweep=4, sweeps=1)
    quarter = math.pi / 2
    assert [s.heading_rad for s in script.steps] == pytest.approx(
        [0, quarter, 2 * quarter, 3 * quarter, 0, 3 * quarter, 2 * quarter, quarter]
    )


def test_a_script_file_plays_its_steps(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(
        'format = "cellbot-command-script"\nversion = 1\n'
        "[[step]]\nduration_s = 1.0\nfrequency_hz = 2.0\nheading_rad = 0.5\n"
        "[[step]]\nduration_s = 0.5\nfrequency_hz = 3.0\nheading_rad = 1.0\namplitude = 0.4\n"
    )
    script = CommandScript.load(path, default_amplitude=0.8)
    assert script.at(0.5).amplitude == 0.8 and script.at(1.2).frequency_hz == 3.0 and script.at(1.6) is None


@pytest.mark.parametrize(
    "text, words",
    [
        ("version = 1\n", "not a command script"),
        ('format = "cellbot-command-script"\nversion = 1\n', "no [[step]]"),
        (
            'format = "cellbot-command-script"\nversion = 1\n[[step]]\nduration_s = 1.0\n',
            "missing frequency_hz",
        ),
        (
            'format = "cellbot-command-script"\nversion = 1\n[[step]]\nduration_s = 1\nfrequency_hz = 500\nheading_rad = 0\n',
            "0 <= frequency_hz <= 100",
        ),
        (
            'format = "cellbot-command-script"\nversion = 1\n[[step]]\nduraton_s = 1\n',
            "unknown key(s) duraton_s",
        ),
    ],
)
def test_bad_script_files_name_the_file_and_the_fix(tmp_path, text, words):
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match="s.toml") as info:
        CommandScript.load(path, default_amplitude=1.0)
    assert words in str(info.value)
