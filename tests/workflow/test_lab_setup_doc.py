"""docs/lab-setup.md: every `cellbot` command in it is one the CLI accepts (the lab-day test runs them)."""

import shlex
from pathlib import Path

from cellbot.cli import build_parser

DOC = Path(__file__).resolve().parents[2] / "docs" / "lab-setup.md"


def doc_commands() -> list[list[str]]:
    lines = [line.strip() for line in DOC.read_text().splitlines() if line.startswith("    cellbot ")]
    return [shlex.split(line)[1:] for line in lines]


def test_every_cellbot_command_of_the_lab_guide_parses():
    commands = doc_commands()
    assert {c[0] for c in commands} >= {"rig", "up", "status", "collect", "learn", "track", "report"}
    parser = build_parser()
    for argv in commands:
        args = parser.parse_args(argv)
        assert callable(args.func), argv


def test_the_lab_day_test_runs_the_guides_workflow_commands():
    test = (Path(__file__).resolve().parents[1] / "integration" / "test_lab_day.py").read_text()
    for argv in doc_commands():
        if argv[0] in ("collect", "learn", "track", "report", "status"):
            assert repr(argv[0]) in test or f'"{argv[0]}"' in test, argv
    assert '"up", "--rig", "lab1.toml", "--sim-camera"' in " ".join(test.split()).replace("[ ", "[")
