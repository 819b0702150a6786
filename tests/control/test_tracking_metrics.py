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


@pytest.mark.parametrize("kwargs, match", [
    ({"positions_um": np.zeros((3, 2))}, "must be equal"),
    ({"positions_um": np.zeros((0, 2)), "references_um": np.zeros((0, 2))}, "no samples"),
    ({"controls_hz": np.zeros(4)}, "controls"),
    ({"dt_s": 0.0}, "dt_s"),
    ({"tolerance_um": -1.0}, "tolerance_um"),
    ({"positions_um": np.full((4, 2), np.nan)}, "non-finite"),
])
def test_bad_input_is_refused(kwargs, match):
    args = {"positions_um": np.zeros((4, 2)), "references_um": np.zeros((4, 2)), "controls_hz": np.zeros((4, 2)),
            "dt_s": 0.1, "tolerance_um": 1.0, **kwargs}
    with pytest.raises(ValueError, match=match):
        tracking_metrics(**args)
