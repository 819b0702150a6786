"""Reference paths: shapes, constant speed along arc length, CSV waypoints with clear errors."""

import numpy as np
import pytest

from cellbot.control.references import ArcLengthPath, circle, lemniscate, line, waypoints_from_csv


def _speeds(path, dt_s=0.05, laps=1.0):
    _, positions = path.samples(dt_s, laps * path.duration_s)
    return np.hypot(*np.diff(positions, axis=0).T) / dt_s


def test_lemniscate_is_a_lemniscate_of_bernoulli():
    a = 120.0
    _, xy = lemniscate(a, 10.0, center_um=(5.0, -7.0)).samples(0.1)
    x, y = (xy - [5.0, -7.0]).T
    assert np.abs((x**2 + y**2) ** 2 - a**2 * (x**2 - y**2)).max() < 1e-5 * a**4
    assert np.abs(x).max() == pytest.approx(a, rel=1e-4)


@pytest.mark.parametrize("path", [lemniscate(100.0, 20.0), circle(50.0, 20.0), line((0, 0), (300, 40), 20.0)])
def test_reference_moves_at_the_chosen_speed(path):
    speeds = _speeds(path)
    np.testing.assert_allclose(speeds[:-1], 20.0, rtol=2e-3)  # chords of a curve are a little shorter


def test_lemniscate_natural_parameter_would_not_be_constant_speed():
    """Why the re-parameterisation exists: equal parameter steps give unequal distances."""
    s = np.linspace(0, 2 * np.pi, 200)
    xy = np.column_stack([np.cos(s), np.sin(s) * np.cos(s)]) / (1 + np.sin(s) ** 2)[:, None]
    steps = np.hypot(*np.diff(xy, axis=0).T)
    assert steps.max() / steps.min() > 1.3


def test_closed_path_repeats_and_open_path_holds_its_end():
    loop = circle(10.0, 5.0)
    np.testing.assert_allclose(loop.position(loop.duration_s + 1.0), loop.position(1.0), atol=1e-9)
    segment = line((0.0, 0.0), (10.0, 0.0), 5.0)
    np.testing.assert_allclose(segment.position([1.0, 2.0, 30.0]), [[5.0, 0.0], [10.0, 0.0], [10.0, 0.0]])


def test_horizon_gives_the_next_n_samples():
    segment = line((0.0, 0.0), (100.0, 0.0), 10.0)
    np.testing.assert_allclose(segment.horizon(1.0, 0.1, 4), [[11, 0], [12, 0], [13, 0], [14, 0]])


@pytest.mark.parametrize(
    "points, match",
    [
        ([[1.0, 2.0]], "at least two distinct points, got 1"),
        ([[1.0, 2.0], [1.0, 2.0]], "at least two distinct points"),
        ([[1.0, np.nan], [3.0, 4.0]], "non-finite"),
        ([1.0, 2.0, 3.0], "shape"),
    ],
)
def test_bad_points_are_refused(points, match):
    with pytest.raises(ValueError, match=match):
        ArcLengthPath(np.array(points), 10.0)


@pytest.mark.parametrize("speed", [0.0, -1.0, float("inf")])
def test_bad_speed_is_refused(speed):
    with pytest.raises(ValueError, match="speed_um_s"):
        circle(10.0, speed)


def test_waypoints_csv(tmp_path):
    f = tmp_path / "square.csv"
    f.write_text("# a square, um\nx_um,y_um\n0,0\n100,0\n\n100,100\n0, 100\n")
    path = waypoints_from_csv(f, 25.0, closed=True)
    assert path.length_um == pytest.approx(400.0)
    np.testing.assert_allclose(path.position([0.0, 6.0, 16.0]), [[0, 0], [100, 50], [0, 0]], atol=1e-9)


@pytest.mark.parametrize(
    "text, match",
    [
        ("x,y\n0,0\n1,1\n", "line 1: header is 'x,y'; it must be `x_um,y_um`"),
        ("x_um,y_um\n0,0\n1,one\n", "line 3: '1,one' is not two numbers"),
        ("x_um,y_um\n0,0\n1,2,3\n", "line 3: 3 values"),
        ("x_um,y_um\n0,0\nnan,2\n", "line 3: 'nan,2' is not finite"),
        ("x_um,y_um\n5,5\n", "at least two distinct points, got 1"),
        ("# only a comment\n", "no waypoints"),
    ],
)
def test_bad_waypoints_file_names_file_line_and_fix(tmp_path, text, match):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(ValueError, match=match) as info:
        waypoints_from_csv(f, 10.0)
    assert str(f) in str(info.value)


def test_missing_waypoints_file(tmp_path):
    with pytest.raises(ValueError, match="cannot read waypoints"):
        waypoints_from_csv(tmp_path / "none.csv", 10.0)
