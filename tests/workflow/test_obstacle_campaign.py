"""`cellbot campaign --obstacles`: goto among random obstacle fields, chance-constrained and nominal.

A quick campaign (one scenario, three fields, lockstep with fixed seeds: the same figures every run): the
chance-constrained runs never touch an obstacle, the JSON has what the report needs, and any run reruns
alone from what the campaign saved with the same outcome.
"""

import json
import shlex

import pytest

from cellbot.cli import build_parser, main
from cellbot.control.obstacle_files import load_obstacles

pytestmark = pytest.mark.slow
FIELDS = 3


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("obstacle_campaign")
    argv = [
        "campaign",
        "--scenarios",
        "1",
        "--obstacles",
        str(FIELDS),
        "--quick",
        "--jobs",
        "1",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    return out, json.loads((out / "campaign.json").read_text())


def test_the_chance_constrained_runs_touch_no_obstacle_and_the_json_has_its_keys(campaign):
    out, c = campaign
    assert c["mode"] == "obstacles" and c["failures"]["count"] == 0
    g = c["goto"]
    assert g["runs"] == FIELDS and 5 <= g["obstacles_per_run"]["median"] <= 15
    for variant in ("chance", "nominal"):
        s = g[variant]
        assert s["runs"] == FIELDS and not s["failures"]
        assert {
            "contacts",
            "runs_with_contact",
            "reached_goal_rate",
            "time_to_goal_s",
            "min_true_clearance_um",
        } <= set(s)
        assert {"median", "p90"} <= set(s["time_to_goal_s"]) and "worst" in s["min_true_clearance_um"]
    assert g["chance"]["contacts"] == 0 and g["chance"]["reached_goal_rate"] == 1.0
    for run in c["per_scenario"][0]["goto"]:
        assert run["chance"]["contacts"] == 0 and run["chance"]["min_true_clearance_um"] > 0
        command = shlex.split(run["rerun"]["chance"])
        assert 5 <= len(load_obstacles(command[command.index("--obstacles") + 1])[0]) <= 15
    report = (out / "report.md").read_text()
    assert "| chance |" in report and "| nominal |" in report and "contacts" in report


def test_a_run_reruns_alone_with_the_same_outcome(campaign, capsys):
    _, c = campaign
    runs = c["per_scenario"][0]["goto"]
    for variant in ("chance", "nominal"):  # a goal with a negative x too (run 2 of this seed)
        assert all(build_parser().parse_args(shlex.split(r["rerun"][variant])[1:]) for r in runs)
    assert min(r["goal_um"][0] for r in runs) < 0
    run = runs[0]
    command = shlex.split(run["rerun"]["nominal"])
    assert command[0] == "cellbot" and "--keep-out-probability" in command
    out = command[command.index("--out") + 1]
    command[command.index("--out") + 1] = out.replace(".npz", "_rerun.npz")
    capsys.readouterr()
    main(command[1:])
    printed = capsys.readouterr().out
    outcome = json.loads(printed[printed.index("{") :])
    for key in ("reached_goal", "time_to_goal_s", "min_true_clearance_um", "contacts"):
        assert outcome[key] == run["nominal"][key], key


def test_bad_arguments_are_one_line_errors(capsys, tmp_path):
    assert main(["campaign", "--obstacles", "-1", "--out", str(tmp_path / "c")]) == 2
    error = capsys.readouterr().err.strip()
    assert "--obstacles -1" in error and error.count("\n") == 0
