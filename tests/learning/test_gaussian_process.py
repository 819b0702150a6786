import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from cellbot.learning import BinnedGaussianProcess, DataError
from cellbot.learning.gaussian_process import bin_samples


def _repeated_inputs(seed=0):
    """Three noisy observations at each of 150 inputs (like three sweep cycles)."""
    rng = np.random.default_rng(seed)
    x = np.tile(rng.uniform(-1, 1, (150, 2)), (3, 1))
    y = np.sin(3 * x[:, 0]) + 0.5 * np.cos(2 * x[:, 1]) + rng.normal(0, 0.2, len(x))
    return x, y


def test_conditioning_on_bins_of_repeats_equals_the_full_gp():
    x, y = _repeated_inputs()
    gp = BinnedGaussianProcess()
    gp.set_hyperparameters(0.8, 0.4, 0.05)
    gp.condition(*bin_samples(x, y, 1e-6))
    assert len(gp.inputs_) == 150
    kernel = ConstantKernel(0.8) * (RBF(0.4) + WhiteKernel(0.05))
    reference = GaussianProcessRegressor(kernel, optimizer=None).fit(x, y)
    grid = np.random.default_rng(1).uniform(-1, 1, (50, 2))
    ref_mean, ref_std = reference.predict(grid, return_std=True)
    mean, std = gp.predict(grid)
    np.testing.assert_allclose(mean, ref_mean, atol=1e-8)
    np.testing.assert_allclose(std, ref_std, atol=1e-8)  # includes the white-noise term, as sklearn's does


def test_fit_finds_hyperparameters_that_predict_held_out_points():
    x, y = _repeated_inputs()
    gp = BinnedGaussianProcess(random_state=0).fit(x, y)
    grid = np.random.default_rng(2).uniform(-0.9, 0.9, (200, 2))
    truth = np.sin(3 * grid[:, 0]) + 0.5 * np.cos(2 * grid[:, 1])
    mean, std = gp.predict(grid)
    assert np.mean(np.abs(mean - truth)) < 0.1
    assert np.sqrt(gp.constant_ * gp.noise_level_) == pytest.approx(0.2, rel=0.25)  # the noise it was given
    assert np.all(std >= np.sqrt(gp.constant_ * gp.noise_level_))


def test_binning_merges_only_nearby_samples():
    x = np.array([[0.0, 0.0], [0.01, 0.0], [1.0, 1.0]])
    inputs, targets, counts = bin_samples(x, np.array([1.0, 3.0, 5.0]), 0.1)
    np.testing.assert_allclose(inputs, [[0.005, 0.0], [1.0, 1.0]])
    np.testing.assert_allclose(targets, [2.0, 5.0])
    np.testing.assert_array_equal(counts, [2, 1])


def test_too_few_samples_is_refused():
    with pytest.raises(DataError, match="at least 10"):
        BinnedGaussianProcess().fit(np.zeros((3, 2)), np.zeros(3))
