"""`cellbot track` checks the schedule against the model before the rig moves (--speed auto, contouring);
`cellbot goto` plans around obstacles (from a file, or those vision sees: --obstacles auto), with one-line
errors for bad obstacle files and goals."""

import json
import logging
from dataclasses import replace

import numpy as np
import pytest

from cellbot.cli import main
from cellbot.control.constraints import KeepOutCircle, Workspace
from cellbot.control.obstacle_files import load_obstacles
from cellbot.control.references import lemniscate
from cellbot.errors import UserError
from cellbot.rig import load_rig
from cellbot.sim import scenario as sc
from cellbot.workflow.runlog import RunLog

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    """A model of the simulated rig from a short circular training run (lockstep, default scenario)."""
    folder = tmp_path_factory.mktemp("track_and_goto")
    assert (
        main(
            [
                "collect",
                "circular",
                "--out",
                str(folder / "circ.npz"),
                "--sweeps",
                "1",
                "--steps-per-sweep",
                "24",
            ]
        )
        == 0
    )
    assert main(["learn", "fit", str(folder / "circ.npz"), "--out", str(folder / "model.npz")]) == 0
    return folder / "model.npz"


def test_an_infeasible_schedule_is_refused_before_moving_with_where_and_why(model_file, tmp_path, capsys):
    out = tmp_path / "fast.npz"
    assert main(["track", "--model", str(model_file), "--speed", "25", "--out", str(out)]) == 2
    error = capsys.readouterr().err.strip()
    assert error.count("\n") == 0 and "infeasible schedule: the path needs 25.0 um/s along" in error
    assert "um of arc, where the model's top speed is" in error and "--speed auto" in error
    assert not out.exists()  # nothing ran


def test_speed_auto_tracks_at_the_fastest_feasible_speed(model_file, tmp_path, capsys):
    out = tmp_path / "auto.npz"
    assert (
        main(["track", "--model", str(model_file), "--speed", "auto", "--size", "20", "--out", str(out)]) == 0
    )
    printed = capsys.readouterr().out
    speed = float(printed.split("speed auto: ")[1].split(" um/s")[0])
    assert 5.0 < speed < 40.0 and RunLog.load(out).metadata["speed_um_s"] == pytest.approx(speed, abs=0.01)
    metrics = json.loads(printed[printed.index("{") :])
    assert metrics["max_contour_error_um"] <= metrics["max_error_um"]


def test_speed_auto_is_not_refused_for_the_hour_its_stand_in_speed_would_take(model_file, tmp_path):
    """A long waypoint path inside the workspace (4 mm): at 1 um/s, the stand-in before --speed auto
    picks the speed, it would take over an hour; the job is judged at the speed auto picks instead."""
    from cellbot.workflow.jobs import JobSpec, PathSpec, check_job

    waypoints = tmp_path / "zigzag.csv"
    waypoints.write_text("x_um,y_um\n" + "".join(f"{(k % 2) * 400},{k * 40}\n" for k in range(11)))
    rig = load_rig()

    def job(speed_um_s):
        path = PathSpec(name=str(waypoints), speed_um_s=speed_um_s)
        return JobSpec("track", str(tmp_path / "z.npz"), model_path=str(model_file), mode="none", path=path)

    with pytest.raises(UserError, match="more than the 3600 s a job may run"):
        check_job(job(1.0), rig)  # a speed given as such is judged
    schedule = check_job(job(1.0), rig, speed_auto=True)
    assert schedule is not None and schedule.auto_speed_um_s > 5.0
    check_job(job(schedule.auto_speed_um_s), rig)  # the job at auto's speed: well within the hour


def test_contouring_follows_an_infeasible_schedule_with_a_warning(model_file, tmp_path, capsys):
    out = tmp_path / "contour.npz"
    assert (
        main(
            [
                "track",
                "--model",
                str(model_file),
                "--speed",
                "28",
                "--size",
                "20",
                "--mode",
                "contouring",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "warning: infeasible schedule" in printed and "contouring slows down" in printed
    metrics = json.loads(printed[printed.index("{") :])
    log = RunLog.load(out)
    assert log.metadata["mode"] == "contouring" and metrics["progress_rate"] < 1.0
    # slower than the schedule, and on until the cellbot is back at the lemniscate's start: the whole path
    scheduled = lemniscate(20.0, 28.0).duration_s / log.metadata["dt_s"]
    assert len(log) > 1.1 * scheduled and not log.metadata.get("stopped")
    covered_um = metrics["progress_rate"] * (len(log) - 1) * log.metadata["dt_s"] * 28.0
    assert covered_um >= 0.95 * lemniscate(20.0, 28.0).length_um, covered_um


def test_a_speed_no_direction_reaches_is_refused_for_tracking_and_warned_of_for_path_following(
    model_file, tmp_path, caplog
):
    """Path following slows down to what the cellbot can, so even a speed beyond its top speed in every
    direction is a path it can follow (the README's answer to the refusal)."""
    from cellbot.workflow.jobs import CONTOURING, JobSpec, PathSpec, check_job

    def job(mode):
        path = PathSpec("circle", 20.0, 500.0)
        return JobSpec("track", str(tmp_path / "t.npz"), model_path=str(model_file), mode=mode, path=path)

    with pytest.raises(UserError, match=r"reaches at most .* in any direction; track at"):
        check_job(job("gp_tabulated"), load_rig())
    schedule = check_job(job(CONTOURING), load_rig())
    assert schedule is not None and not schedule.reachable
    assert "path following goes along the path as fast as the cellbot can" in caplog.text
    # asked for (a comparison of controllers at that speed: --allow-infeasible, the campaign), tracking runs
    caplog.clear()
    assert check_job(replace(job("gp_tabulated"), allow_infeasible=True), load_rig()) is not None
    assert "tracking anyway" in caplog.text


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--speed", "fast"], "is not a speed"),
        (["--speed", "-3"], "positive"),
        (["--speed", "nan"], "not finite"),
        (["--speed", "auto", "--margin", "1.5"], "--margin"),
    ],
)
def test_bad_speed_options_are_one_line_errors(model_file, tmp_path, capsys, argv, match):
    code = None
    try:
        code = main(["track", "--model", str(model_file), "--out", str(tmp_path / "x.npz"), *argv])
    except SystemExit as exc:  # argparse's own usage error
        code = exc.code
    assert code == 2 and match in capsys.readouterr().err


def test_goto_reports_reached_goal_time_and_clearances_as_json(model_file, tmp_path, capsys):
    obstacles = tmp_path / "cells.csv"
    obstacles.write_text("x_um,y_um,radius_um\n60,2,10\n")
    assert (
        main(
            [
                "goto",
                "--goal",
                "120,0",
                "--obstacles",
                str(obstacles),
                "--model",
                str(model_file),
                "--out",
                str(tmp_path / "g.npz"),
                "--json",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    outcome = json.loads(printed[printed.index("{") :])
    assert outcome["reached_goal"] and 0 < outcome["time_to_goal_s"] < 60
    assert outcome["min_clearance_um"] > 0 and outcome["min_true_clearance_um"] > 0  # outline never touched


@pytest.mark.parametrize(
    "obstacles, goal, match",
    [
        ("x_um,y_um\n60,0\n", "120,0", "missing radius_um"),
        ("x_um,y_um,radius_um\n60,nan,5\n", "120,0", "not finite"),
        ("x_um,y_um,radius_um\n60,0,-5\n", "120,0", "give a positive radius"),
        ("x_um,y_um,radius_um\n120,0,10\n", "120,0", "the goal (120.0, 0.0) um is inside an obstacle"),
        ("x_um,y_um,radius_um\n3,0,5\n", "120,0", "overlaps the cellbot's start"),
    ],
)
def test_bad_obstacles_or_goal_are_one_line_errors_and_nothing_moves(
    model_file, tmp_path, capsys, obstacles, goal, match
):
    path = tmp_path / "cells.csv"
    path.write_text(obstacles)
    out = tmp_path / "g.npz"
    assert (
        main(
            ["goto", "--goal", goal, "--obstacles", str(path), "--model", str(model_file), "--out", str(out)]
        )
        == 2
    )
    error = capsys.readouterr().err.strip()
    assert match in error and error.count("\n") == 0
    assert not out.exists()


def test_goto_obstacles_auto_steers_around_the_cells_the_camera_sees(model_file, tmp_path, capsys):
    """The scenario's obstacle cells are rendered and solid; the one on the straight line to the goal
    would be hit by a run that ignored what vision found."""
    cells = [(60.0, 2.0, 10.0), (90.0, -35.0, 8.0)]
    scenario = tmp_path / "cells.toml"
    sc.with_obstacle_cells(sc.load_default(), cells).dump(scenario)
    out = tmp_path / "g.npz"
    argv = ["goto", "--scenario", str(scenario), "--goal", "120,0", "--obstacles", "auto"]
    assert main([*argv, "--model", str(model_file), "--out", str(out), "--json"]) == 0
    printed = capsys.readouterr().out
    outcome = json.loads(printed[printed.index("{") :])
    seen_file = tmp_path / "g.obstacles.csv"
    assert RunLog.load(out).metadata["obstacles"] == str(seen_file)  # the run kept out of what vision saw
    seen, _ = load_obstacles(seen_file)
    for x, y, r in cells:
        hit = min(seen, key=lambda c: np.hypot(c.center_um[0] - x, c.center_um[1] - y))
        assert np.hypot(hit.center_um[0] - x, hit.center_um[1] - y) < 3.0 and hit.radius_um >= 0.7 * r
    assert outcome["reached_goal"] and outcome["contacts"] == 0
    truth = RunLog.load(out).array("true_position_um")
    true_cells = Workspace(
        circles=tuple(KeepOutCircle((x, y), r) for x, y, r in cells),
        robot_radius_um=load_rig(None).control.robot_radius_um,
    )
    assert true_cells.clearance_um(truth).min() > 0  # the true outline never touched a true cell


def test_a_track_in_lockstep_warns_of_its_schedule_once(model_file, tmp_path, caplog):
    """The CLI checks the job before the rig comes up and the lockstep executor checks it again: the
    refusals are the CLI's, the warnings the executor's alone (they were printed twice)."""
    caplog.set_level(logging.WARNING)
    out = tmp_path / "fast.npz"
    args = ["track", "--model", str(model_file), "--speed", "500", "--size", "20", "--out", str(out)]
    assert main([*args, "--allow-infeasible"]) == 0
    warned = [r.getMessage() for r in caplog.records if "tracking anyway" in r.getMessage()]
    assert len(warned) == 1, warned
    caplog.clear()
    assert main([*args, "--force"]) != 0  # without --allow-infeasible: still refused, by the CLI
    assert not [r for r in caplog.records if "tracking anyway" in r.getMessage()]
