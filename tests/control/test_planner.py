"""Planning among obstacles (visibility graph) and obstacle files with one-line errors."""

import numpy as np
import pytest
import shapely

from cellbot.control.constraints import KeepOutCircle, KeepOutPolygon, Workspace
from cellbot.control.obstacle_files import load_obstacles
from cellbot.control.planner import PlanningError, plan_path


def _clear_of(path, workspace, gap_um):
    """Every point of the polyline keeps gap_um beyond the cellbot's radius from every zone."""
    dense = np.vstack([np.linspace(a, b, 200) for a, b in zip(path[:-1], path[1:])])
    return workspace.clearance_um(dense).min() >= gap_um - 1e-6


def test_free_space_is_a_straight_line():
    path = plan_path((0, 0), (100, 50), Workspace(robot_radius_um=8.0))
    assert np.array_equal(path, [[0, 0], [100, 50]])


def test_the_path_goes_around_obstacles_and_is_nearly_shortest():
    workspace = Workspace(
        (-50, -80, 250, 80),
        (KeepOutCircle((60, 0), 15), KeepOutCircle((120, 5), 12)),
        (KeepOutPolygon(((150, -30), (170, -30), (170, 30), (150, 30))),),
        robot_radius_um=8.0,
    )
    path = plan_path((0, 0), (220, 0), workspace)
    assert np.array_equal(path[0], [0, 0]) and np.array_equal(path[-1], [220, 0])
    assert _clear_of(path, workspace, 2.0)  # the planner's clearance beyond the radius
    length = np.hypot(*np.diff(path, axis=0).T).sum()
    assert 220 < length < 260


def test_start_or_goal_inside_an_obstacle_or_a_closed_off_goal_are_one_line_errors():
    workspace = Workspace((-100, -100, 100, 100), (KeepOutCircle((50, 0), 10),), robot_radius_um=8.0)
    with pytest.raises(PlanningError, match=r"the goal \(45.0, 0.0\) um is inside an obstacle"):
        plan_path((0, 0), (45, 0), workspace)
    with pytest.raises(PlanningError, match="the start .* is inside an obstacle"):
        plan_path((55, 5), (0, 0), workspace)
    with pytest.raises(PlanningError, match="outside the workspace"):
        plan_path((0, 0), (98, 0), workspace)
    ring = tuple(
        KeepOutCircle((60 * np.cos(a), 60 * np.sin(a)), 12)
        for a in np.linspace(0, 2 * np.pi, 16, endpoint=False)
    )
    with pytest.raises(PlanningError, match="no collision-free path"):
        plan_path((0, 0), (0, 90), Workspace((-100, -100, 100, 100), ring, robot_radius_um=8.0))


def test_obstacle_files_csv_and_toml(tmp_path):
    csv_file = tmp_path / "obstacles.csv"
    csv_file.write_text("# cells seen at 10x\nx_um,y_um,radius_um\n40,-10,8\n-20.5,30,4\n")
    circles, polygons = load_obstacles(csv_file)
    assert (
        circles == (KeepOutCircle((40.0, -10.0), 8.0), KeepOutCircle((-20.5, 30.0), 4.0)) and polygons == ()
    )
    toml_file = tmp_path / "obstacles.toml"
    toml_file.write_text(
        "[[circle]]\nx_um = 1.0\ny_um = 2.0\nradius_um = 3.0\n\n"
        "[[polygon]]\nvertices_um = [[0.0, 30.0], [20.0, 30.0], [10.0, 45.0]]\n"
    )
    circles, polygons = load_obstacles(toml_file)
    assert circles == (KeepOutCircle((1.0, 2.0), 3.0),) and polygons[0].vertices_um[2] == (10.0, 45.0)


@pytest.mark.parametrize(
    "name, text, match",
    [
        ("a.csv", "x_um,y_um\n1,2\n", "missing radius_um"),
        ("a.csv", "x_um,y_um,radius_um\n1,nan,3\n", "line 2: .* is not finite"),
        ("a.csv", "x_um,y_um,radius_um\n1,2,-3\n", "line 2: radius_um = -3; give a positive radius"),
        ("a.csv", "x_um,y_um,radius_um\n1,2\n", "line 2: 2 values"),
        ("a.csv", "x_um,y_um,radius_um\n1,two,3\n", "not three numbers"),
        ("a.csv", "", "no obstacles"),
        ("a.toml", "[[polygon]]\nvertices_um = [[0.0, 0.0], [1.0, 1.0]]\n", "polygon 1: give at least 3"),
        ("a.toml", "[[circle]]\nx_um = 1.0\n", "circle 1: give exactly x_um, y_um and radius_um"),
        ("a.toml", "walls = 3\n", "unknown key"),
    ],
)
def test_bad_obstacle_files_are_one_line_errors(tmp_path, name, text, match):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as error:
        load_obstacles(path)
    assert "\n" not in str(error.value) and str(path) in str(error.value)


def test_grown_circles_circumscribe_the_true_circle():
    workspace = Workspace(circles=(KeepOutCircle((0, 0), 10),), robot_radius_um=5.0)
    path = plan_path((-40, 0.5), (40, 0.5), workspace)
    assert _clear_of(path, workspace, 2.0) and len(path) > 2
    assert shapely.LineString(path).length < 100


def test_a_start_inside_the_clearance_leaves_it_by_the_shortest_way_first():
    """Flow carried the cellbot within the clearance before goto planned: it is free, so it gets a path,
    whose first leg is the shortest way out of the grown zone."""
    workspace = Workspace((-100, -100, 100, 100), (KeepOutCircle((50, 0), 10),), robot_radius_um=8.0)
    # 1 um beyond the outline's contact, inside the 2 um clearance
    start = np.array([50.0 - 10 - 8 - 1.0, 0.0])
    path = plan_path(start, (-60, 0), workspace)
    assert np.array_equal(path[0], start) and np.array_equal(path[-1], [-60, 0])
    assert np.hypot(*(path[1] - start)) < 1.5  # out: 1 um, plus the polygon's and the vertices' slack
    assert _clear_of(path[1:], workspace, 2.0)


def test_a_start_overlapping_a_zone_is_refused():
    workspace = Workspace((-100, -100, 100, 100), (KeepOutCircle((50, 0), 10),), robot_radius_um=8.0)
    touching = np.array([50.0, 17.0])  # the outline overlaps the circle by 1 um
    with pytest.raises(PlanningError, match=r"the start \(50.0, 17.0\) um is inside an obstacle"):
        plan_path(touching, (0, 60), workspace)
