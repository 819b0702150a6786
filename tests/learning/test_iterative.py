import numpy as np
import pytest

from cellbot.learning import CellbotModel, DataError, novel_samples, refine

from .conftest import circular_run, heading_bias, known_map

GAIN = known_map(np.radians(-40), (12.0, 10.0), -1)


def _half_integer_bias(u):
    """A disturbance that only shows between the integer training frequencies."""
    f = np.hypot(u[:, 0], u[:, 1])
    return heading_bias(u) + np.column_stack([8 * np.sin(np.pi * f) ** 2, np.zeros(len(u))])


def test_refine_adds_only_uncovered_samples_and_improves_there():
    circular = circular_run(GAIN, noise=1.0, disturbance=_half_integer_bias, seed=1)
    model = CellbotModel.fit(circular, lag_s=0.0)
    tracking = circular_run(GAIN, noise=1.0, disturbance=_half_integer_bias, frequencies=(1.5, 2.5, 3.5), seed=2)
    repeat = circular_run(GAIN, noise=1.0, disturbance=_half_integer_bias, seed=3)
    assert len(novel_samples(model, repeat)) == 0
    refined, added = refine(model, tracking.merge(repeat))
    assert added == len(tracking)
    assert len(refined.training_u) == len(circular) + len(tracking)
    check = circular_run(GAIN, disturbance=_half_integer_bias, frequencies=(1.5, 2.5, 3.5), seed=4)
    before = np.mean(np.abs(model.predict_velocity(check.command)[0] - check.velocity))
    after = np.mean(np.abs(refined.predict_velocity(check.command)[0] - check.velocity))
    assert after < 0.6 * before
    assert refined.metadata["sources"] == ["synthetic-1", "synthetic-2", "synthetic-3"]


def test_refine_refuses_another_unit():
    model = CellbotModel.fit(circular_run(GAIN), lag_s=0.0, with_gp=False)
    run = circular_run(GAIN)
    other = type(run).from_arrays(run.time_s, run.position, run.frequency_hz, run.heading_rad, run.velocity,
                                  position_unit="px")
    with pytest.raises(DataError, match="px/s"):
        refine(model, other)
