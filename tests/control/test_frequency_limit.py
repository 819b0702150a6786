"""The one rule between the driver's, the rig file's and a model's f_max: the smallest known one applies."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from cellbot.control import MpcConfig, MpcController
from cellbot.control.frequency_limit import DRIVER, MODEL, RIG_FILE, frequency_limit

from .fake_model import AffineModel

LIMITS_HZ = (None, 3.0, 5.0, 20.0)  # None: that limit is not known where the rule is applied


@pytest.mark.parametrize(
    "driver_hz, rig_hz, model_hz", list(itertools.product(LIMITS_HZ, LIMITS_HZ[1:], LIMITS_HZ))
)
def test_the_smallest_known_limit_applies_and_names_itself(driver_hz, rig_hz, model_hz):
    limit = frequency_limit(rig_hz, driver_hz=driver_hz, model_hz=model_hz)
    known = {DRIVER: driver_hz, RIG_FILE: rig_hz, MODEL: model_hz}
    known = {source: hz for source, hz in known.items() if hz is not None}
    assert limit.hz == min(known.values())
    first_smallest = next(source for source, hz in known.items() if hz == limit.hz)  # driver, rig, model
    assert limit.source == first_smallest
    assert str(limit) == f"{limit.hz:g} Hz ({limit.source})"


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
@pytest.mark.parametrize("which", ["rig_hz", "driver_hz", "model_hz"])
def test_a_limit_that_is_no_positive_frequency_is_refused(which, bad):
    values = {"rig_hz": 5.0, "driver_hz": 20.0, "model_hz": 10.0, which: bad}
    rig_hz = values.pop("rig_hz")
    with pytest.raises(ValueError, match="positive frequency"):
        frequency_limit(rig_hz, **values)


@pytest.mark.parametrize("rig_hz, model_hz", [(5.0, 20.0), (20.0, 5.0), (3.0, 3.0)])
def test_the_controller_commands_within_the_rule(rig_hz, model_hz):
    controller = MpcController(
        MpcConfig(rig="testrig", f_max_hz=rig_hz), AffineModel(np.eye(2), f_max_hz=model_hz)
    )
    assert controller.f_max_hz == frequency_limit(rig_hz, model_hz=model_hz).hz
    far = np.tile([1e4, 0.0], (controller.config.horizon, 1))
    result = controller.step(np.zeros(2), far)
    assert result.ok and result.command.frequency_hz <= min(rig_hz, model_hz) + 1e-9
