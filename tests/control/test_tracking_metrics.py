"""Tracking metrics on runs whose answers are known."""

import numpy as np
import pytest

from cellbot.control.metrics import tracking_metrics


def test_known_run():
    references = np.zeros((4, 2))
    positions = np.array([[3.0, 4.0], [0.0, 1.0], [0.0, 0.0], [-6.0, 8.0]])  # errors 5, 1, 0, 10
    controls = np.array([[1.0, 0.0], [0.0, 2.0], [0.0, 0.0], [3.0, 4.0]])
    m = tracking_metrics(positions, references, controls, dt_s=0.1, tolerance_um=2.0)
    assert m.samples == 4 and m.mean_error_um == pytest.approx(4.0) and m.max_error_um == 10.0
    assert m.rms_error_um == pytest.approx(np.sqrt((25 + 1 + 0 + 100) / 4))
    assert m.fraction_within_tolerance == 0.5 and m.time_within_tolerance_s == pytest.approx(0.2)
    assert m.control_effort_hz2_s == pytest.approx((1 + 4 + 0 + 25) * 0.1)
    assert m.to_dict()["max_error_um"] == 10.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"positions_um": np.zeros((3, 2))}, "must be equal"),
        ({"positions_um": np.zeros((0, 2)), "references_um": np.zeros((0, 2))}, "no samples"),
        ({"controls_hz": np.zeros(4)}, "controls"),
        ({"dt_s": 0.0}, "dt_s"),
        ({"tolerance_um": -1.0}, "tolerance_um"),
        ({"positions_um": np.full((4, 2), np.nan)}, "non-finite"),
    ],
)
def test_bad_input_is_refused(kwargs, match):
    args = {
        "positions_um": np.zeros((4, 2)),
        "references_um": np.zeros((4, 2)),
        "controls_hz": np.zeros((4, 2)),
        "dt_s": 0.1,
        "tolerance_um": 1.0,
        **kwargs,
    }
    with pytest.raises(ValueError, match=match):
        tracking_metrics(**args)


def test_contour_error_is_the_distance_to_the_path_not_to_the_scheduled_point():
    references = np.column_stack([np.linspace(0.0, 90.0, 10), np.zeros(10)])  # along x at 100 um/s
    positions = np.column_stack([np.linspace(0.0, 45.0, 10), np.full(10, 3.0)])  # half as fast, 3 um off
    m = tracking_metrics(positions, references, np.zeros((10, 2)), dt_s=0.1, tolerance_um=1.0)
    assert m.mean_contour_error_um == pytest.approx(3.0) and m.max_contour_error_um == pytest.approx(3.0)
    assert m.max_error_um == pytest.approx(np.hypot(45.0, 3.0))
    assert m.progress_rate == pytest.approx(0.5)


def test_progress_is_not_jumped_across_where_the_path_crosses_itself():
    from cellbot.control.references import lemniscate

    path = lemniscate(60.0, 10.0)
    times, references = path.samples(0.1)
    m = tracking_metrics(
        references, references, np.zeros_like(references), dt_s=0.1, tolerance_um=1.0, path_speed_um_s=10.0
    )
    assert m.mean_contour_error_um == pytest.approx(0.0, abs=1e-9)
    assert m.progress_rate == pytest.approx(1.0, abs=0.01)
    # held at the start: no progress, though the path passes near it again at the end of the lap
    m = tracking_metrics(
        np.repeat(references[:1], len(times), axis=0),
        references,
        np.zeros_like(references),
        dt_s=0.1,
        tolerance_um=1.0,
        path_speed_um_s=10.0,
    )
    assert m.progress_rate == pytest.approx(0.0, abs=1e-9)
