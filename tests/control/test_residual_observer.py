"""The residual observer: a model's persistent miss corrected during the run, pure noise left alone."""

from dataclasses import replace

import numpy as np
import pytest

from cellbot.control import MpcConfig, MpcController
from cellbot.control.references import circle
from cellbot.control.residual_observer import MIN_SAMPLES, ResidualObserver

from .fake_model import LAB_LIKE_GAIN, AffineModel

UNKNOWN_FLOW = np.array([6.0, -4.0])  # um/s the plant has and the model does not


def _tracking_error(
    mode: str, time_constant_s: float, flow=UNKNOWN_FLOW, noise=0.0
) -> tuple[float, np.ndarray]:
    """Mean error (um) tracking a circle, after the first 3 s, and the observer's last correction."""
    model = AffineModel(LAB_LIKE_GAIN)
    config = MpcConfig(rig="testrig", mode=mode, residual_time_constant_s=time_constant_s)
    controller = MpcController(config, model)
    path, rng = circle(40.0, 15.0), np.random.default_rng(3)
    p, errors = path.position(0.0), []
    for k in range(150):
        result = controller.step(p, path.horizon(k * 0.1, 0.1, 4))
        p = p + 0.1 * (model.velocity(result.command.control) + flow) + rng.normal(0, noise, 2)
        errors.append(np.hypot(*(p - path.position((k + 1) * 0.1))))
    return float(np.mean(errors[30:])), controller._observer.correction


@pytest.mark.parametrize("mode", ["gp_constant", "gp_along_horizon", "gp_tabulated"])
def test_a_flow_the_model_lacks_is_learned_and_the_tracking_lag_goes(mode):
    without, _ = _tracking_error(mode, 0.0)
    with_observer, correction = _tracking_error(mode, 1.0)
    np.testing.assert_allclose(correction, UNKNOWN_FLOW, atol=0.5)
    assert with_observer < 0.3 * without


def test_the_naive_mpc_stays_the_papers():
    (with_observer, correction), (without, _) = _tracking_error("none", 1.0), _tracking_error("none", 0.0)
    assert with_observer == without and not correction.any()


def test_noise_alone_gives_no_correction():
    """A model that is right and Brownian motion of 0.3 um a period (3 um/s of velocity noise): the
    observer's mean rarely leaves its significance margin, and then by a hair."""
    observer = ResidualObserver(time_constant_s=2.0, dt_s=0.1)
    rng, p = np.random.default_rng(0), np.zeros(2)
    corrections = []
    for _ in range(3000):
        observer.expect(p, np.array([5.0, 0.0]))
        p = p + 0.1 * np.array([5.0, 0.0]) + rng.normal(0.0, 0.3, 2)
        observer.measure(p)
        corrections.append(np.abs(observer.correction).max())
    assert np.mean(np.array(corrections) > 0) < 0.03 and np.mean(corrections) < 0.01


def test_a_broken_measurement_is_skipped_and_a_reset_forgets():
    observer = ResidualObserver(time_constant_s=1.0, dt_s=0.1, significance=0.0)
    for _ in range(MIN_SAMPLES):
        observer.expect(np.zeros(2), np.zeros(2))
        observer.measure(np.array([1.0, 0.0]))  # 10 um/s the model missed
    np.testing.assert_allclose(observer.correction, [10.0, 0.0])
    observer.expect(np.zeros(2), np.zeros(2))
    observer.measure(np.array([np.nan, 0.0]))
    np.testing.assert_allclose(observer.correction, [10.0, 0.0])
    observer.reset()
    assert not observer.correction.any()


def test_off_by_default():
    assert MpcConfig(rig="testrig").residual_time_constant_s == 0.0
    assert replace(MpcConfig(rig="testrig"), residual_time_constant_s=2.0).residual_time_constant_s == 2.0
