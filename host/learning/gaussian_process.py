"""Gaussian-process regression with the paper's kernel C * (RBF + white noise), made fast.

scikit-learn's optimiser costs O(n^3) per likelihood evaluation, minutes at the
lab's n ~ 2400, and its predict with std is O(n^2) per point. Here:

1. Hyperparameters (C, length scale, eta) are fitted by scikit-learn's
   `GaussianProcessRegressor` on a random subsample (`optimizer_points`); the
   likelihood surface of 400 points of a smooth 2-D function is already sharp.
2. All samples are then binned on a grid of `bin_fraction` length scales. Repeated
   observations at one input are exactly one observation of their mean with
   noise variance divided by their count; within a small cell the inputs are
   replaced by their mean, an error of order bin_fraction^2. The number of bins
   is bounded by the input area, not by the number of samples.
3. The posterior is conditioned on the bins with fixed hyperparameters via one
   Cholesky factorisation; alpha and the inverse covariance are cached, so a
   batch predict is two matrix products.

The reported std is that of a new measurement: it includes the white-noise term
C * eta, which is what coverage of measured velocities needs, times `std_scale_`
(1 unless a calibration on data the model did not see set it: CellbotModel.calibrate_sigma).
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.spatial.distance import cdist
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from ..errors import DataError


class BinnedGaussianProcess:
    """One output GP, kernel C * (RBF(length_scale) + eta * white).

    optimizer_points: samples the hyperparameter optimiser sees (subsampled).
    n_restarts: extra optimiser starts from random hyperparameters.
    length_scale_bounds: bounds in input units; the lower bound keeps the optimiser
        out of the degenerate near-zero length scale that memorises repeated inputs.
    bin_fraction: conditioning cell size as a fraction of the fitted length scale.
    random_state: seed of the subsample and the restarts.
    """

    def __init__(
        self,
        optimizer_points: int = 300,
        n_restarts: int = 0,
        length_scale_bounds: tuple[float, float] = (0.05, 10.0),
        bin_fraction: float = 0.3,
        random_state: int = 0,
    ):
        self.optimizer_points = optimizer_points
        self.n_restarts = n_restarts
        self.length_scale_bounds = length_scale_bounds
        self.bin_fraction = bin_fraction
        self.random_state = random_state

    def fit(self, x: np.ndarray, y: np.ndarray) -> BinnedGaussianProcess:
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        if len(x) < 10:
            raise DataError(f"a Gaussian process needs at least 10 samples (got {len(x)})")
        rng = np.random.default_rng(self.random_state)
        pick = rng.choice(len(x), size=min(self.optimizer_points, len(x)), replace=False)
        scale = float(np.var(y[pick])) or 1.0
        kernel = ConstantKernel(scale, (scale * 1e-4, scale * 1e4)) * (
            RBF(0.3, self.length_scale_bounds) + WhiteKernel(0.1, (1e-4, 1e2))
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            fitted = (
                GaussianProcessRegressor(
                    kernel, n_restarts_optimizer=self.n_restarts, random_state=self.random_state
                )
                .fit(x[pick], y[pick])
                .kernel_
            )
        self.set_hyperparameters(
            fitted.k1.constant_value, fitted.k2.k1.length_scale, fitted.k2.k2.noise_level
        )
        return self.condition(*bin_samples(x, y, self.bin_fraction * self.length_scale_))

    def set_hyperparameters(
        self, constant: float, length_scale: float, noise_level: float, std_scale: float = 1.0
    ) -> None:
        self.constant_, self.length_scale_, self.noise_level_ = (
            float(constant),
            float(length_scale),
            float(noise_level),
        )
        self.std_scale_ = float(std_scale)

    def condition(self, inputs: np.ndarray, targets: np.ndarray, counts: np.ndarray) -> BinnedGaussianProcess:
        """Posterior on binned data (mean target and sample count per input), hyperparameters fixed."""
        self.inputs_, self.targets_, self.counts_ = inputs, targets, counts
        covariance = self._kernel(inputs, inputs)
        covariance[np.diag_indices_from(covariance)] += self.constant_ * self.noise_level_ / counts
        factor = cho_factor(covariance, lower=True)
        self.alpha_ = cho_solve(factor, targets)
        self.inverse_ = cho_solve(factor, np.eye(len(inputs)))
        return self

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mean, std) at inputs x (m, d); std of a new measurement (noise included)."""
        cross = self._kernel(np.asarray(x, dtype=float), self.inputs_)
        mean = cross @ self.alpha_
        explained = ((cross @ self.inverse_) * cross).sum(axis=1)
        variance = self.constant_ * (1.0 + self.noise_level_) - explained
        return mean, self.std_scale_ * np.sqrt(np.maximum(variance, self.constant_ * self.noise_level_))

    def predict_mean(self, x: np.ndarray) -> np.ndarray:
        """The posterior mean alone: one product with the cached alpha, without the std's O(n^2) per point."""
        return self._kernel(np.asarray(x, dtype=float), self.inputs_) @ self.alpha_

    def _kernel(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return self.constant_ * np.exp(cdist(a, b, "sqeuclidean") * (-0.5 / self.length_scale_**2))


def bin_samples(x: np.ndarray, y: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean input, mean target, count) per grid cell of the given width, cells in sorted order."""
    cells = np.floor(x / width).astype(np.int64)
    _, cell_of, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    cell_of = cell_of.ravel()
    inputs = (
        np.stack([np.bincount(cell_of, weights=x[:, d]) for d in range(x.shape[1])], axis=1) / counts[:, None]
    )
    return inputs, np.bincount(cell_of, weights=y) / counts, counts.astype(float)
