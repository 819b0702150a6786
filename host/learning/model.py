"""The learned cellbot model the controller consumes: linear actuation + GP disturbance.

    stage velocity = gain_matrix @ u + disturbance(u),   u = f [cos heading, sin heading]

`disturbance` is the drift plus, per axis, a Gaussian process on the residual
of the linear map, with inputs u / f_max_hz (continuous in the heading, no seam
at 0 / 2 pi, and every heading meets at f = 0). A model without GP (the naive
baseline) has disturbance = drift and std = the linear fit's residual std.

`lag_s` is the command-to-motion dead time found in training; the map relates a
command to the velocity lag_s later, and evaluation pairs samples the same way.

Files: .npz + JSON header (see archive.py) holding the calibration, the kernel
hyperparameters, the training samples and the binned conditioning set; loading
re-runs the same factorisation on the same arrays, so predictions are
bit-identical to the fitted model's.
"""

from __future__ import annotations

import copy
import logging
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError
from .archive import read_archive, write_archive
from .calibration import ActuationCalibration, check_frequencies
from .dataset import Dataset
from .gaussian_process import BinnedGaussianProcess
from .lag import align_commands, estimate_lag

FORMAT = "cellbot-model"
VERSION = 1
AXES = ("x", "y")
ONE_SIGMA_SHARE = 0.6827  # share of a Gaussian within 1 sigma
MIN_CALIBRATION_SAMPLES = 20
log_warning = logging.getLogger(__name__).warning


class CellbotModel:
    """Velocity model v = gain_matrix @ u + disturbance(u), mean and std, in velocity_unit."""

    def __init__(
        self,
        calibration: ActuationCalibration,
        velocity_unit: str,
        f_max_hz: float,
        *,
        lag_s: float = 0.0,
        processes: tuple[BinnedGaussianProcess, ...] | None = None,  # one per axis
        training_u: np.ndarray,
        training_velocity: np.ndarray,
        metadata: dict[str, Any] | None = None,
    ):
        self.calibration = calibration
        self.velocity_unit = velocity_unit
        self.f_max_hz = float(f_max_hz)
        self.lag_s = float(lag_s)
        self.processes = processes
        self.training_u = training_u
        self.training_velocity = training_velocity
        self.metadata = dict(metadata or {})
        self.revision = 0  # raised by whatever changes the model in place (online learning's checks)

    # ---- building ----------------------------------------------------------------

    @classmethod
    def fit(
        cls,
        dataset: Dataset,
        *,
        gaussian_process: BinnedGaussianProcess | None = None,
        with_gp: bool = True,
        lag_s: float | None = None,
        max_lag_s: float = 2.0,
        f_max_hz: float | None = None,
        fallback_lag_s: float | None = None,
    ) -> CellbotModel:
        """Learn from a dataset: lag (estimated unless given), calibration, then per-axis GPs.

        gaussian_process: settings for both axes' GPs (default BinnedGaussianProcess()).
        with_gp=False builds the linear baseline. fallback_lag_s: the lag to use, with a
        warning, when the data are too fragmented to estimate one (None: raise DataError).
        """
        check_frequencies(dataset.command)  # as recorded: a lag between frames blends commands into others
        lag = float(lag_s) if lag_s is not None else _estimated_lag(dataset, max_lag_s, fallback_lag_s)
        aligned = align_commands(dataset, lag)
        metadata = {
            "rig": dataset.metadata.get("rig", ""),
            "sources": list(dataset.metadata.get("sources", [])),
        }
        return cls.from_samples(
            aligned.command,
            aligned.velocity,
            aligned.velocity_unit,
            f_max_hz or float(dataset.frequency_hz.max()),
            lag_s=lag,
            gaussian_process=(gaussian_process or BinnedGaussianProcess()) if with_gp else None,
            metadata=metadata,
        )

    @classmethod
    def from_samples(
        cls,
        u: np.ndarray,
        velocity: np.ndarray,
        velocity_unit: str,
        f_max_hz: float,
        *,
        lag_s: float = 0.0,
        gaussian_process: BinnedGaussianProcess | None = None,
        metadata: dict[str, Any] | None = None,
        calibration: ActuationCalibration | None = None,
    ) -> CellbotModel:
        """Learn from aligned (command, velocity) pairs; no GP when gaussian_process is None. A given
        calibration is kept (the GPs learn the residual of it) instead of fitted to these pairs."""
        if f_max_hz <= 0:
            raise DataError(f"f_max_hz must be > 0 (got {f_max_hz})")
        calibration = calibration or ActuationCalibration().fit(u, velocity)
        processes = None
        if gaussian_process is not None:
            residual = velocity - calibration.predict(u)
            processes = tuple(
                copy.deepcopy(gaussian_process).fit(u / f_max_hz, residual[:, axis]) for axis in range(2)
            )
        return cls(
            calibration,
            velocity_unit,
            f_max_hz,
            lag_s=lag_s,
            processes=processes,
            training_u=np.asarray(u, dtype=float),
            training_velocity=np.asarray(velocity, dtype=float),
            metadata=metadata,
        )

    def linear_only(self) -> CellbotModel:
        """The same calibration without GP: the naive baseline."""
        return CellbotModel(
            self.calibration,
            self.velocity_unit,
            self.f_max_hz,
            lag_s=self.lag_s,
            training_u=self.training_u,
            training_velocity=self.training_velocity,
            metadata=self.metadata,
        )

    def calibrate_sigma(self, dataset: Dataset) -> CellbotModel:
        """A copy whose GP std is scaled per axis so that 68.3 % of `dataset`'s errors (paired with the lag)
        fall within 1 sigma, as for a Gaussian. The dataset must be one the model did not learn from as
        such: a tracking run, whose rapidly changing commands meet transients that circular training's
        slow sweeps do not show (the GP's own noise estimate is then over-confident by 1.2-6x)."""
        aligned = align_commands(dataset, self.lag_s)
        return self.sigma_scaled_on(aligned.command, aligned.velocity)

    def sigma_scaled_on(self, u: np.ndarray, velocity: np.ndarray) -> CellbotModel:
        """`calibrate_sigma` on lag-paired samples: commands u (n, 2) and the velocities they caused (n, 2).
        Fewer than MIN_CALIBRATION_SAMPLES leave the model as it is."""
        if not self.has_gp or len(u) < MIN_CALIBRATION_SAMPLES:
            return self
        processes = copy.deepcopy(self.processes) or ()
        for gp in processes:
            gp.std_scale_ = 1.0
        model = CellbotModel(
            self.calibration,
            self.velocity_unit,
            self.f_max_hz,
            lag_s=self.lag_s,
            processes=processes,
            training_u=self.training_u,
            training_velocity=self.training_velocity,
            metadata=self.metadata,
        )
        mean, std = model.predict_velocity(u)
        z = np.abs(velocity - mean) / std
        for axis, gp in enumerate(processes):
            gp.std_scale_ = float(np.quantile(z[:, axis], ONE_SIGMA_SHARE))
        return model

    # ---- the interface the controller uses -----------------------------------------

    @property
    def gain_matrix(self) -> np.ndarray:
        return self.calibration.gain_matrix_

    @property
    def rig(self) -> str:
        """The rig the training data came from (a controller refuses a model of another rig)."""
        return str(self.metadata.get("rig", ""))

    @property
    def has_gp(self) -> bool:
        return self.processes is not None

    def disturbance(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """u: (n, 2) command vectors f [cos h, sin h]; (mean, std) each (n, 2) of the velocity
        not explained by gain_matrix @ u (drift included), in velocity_unit."""
        u = np.asarray(u, dtype=float)
        if u.ndim != 2 or u.shape[1] != 2:
            raise ValueError(f"u must have shape (n, 2), got {u.shape}")
        if self.processes is None:
            return (
                np.broadcast_to(self.calibration.drift_, u.shape).copy(),
                np.broadcast_to(self.calibration.residual_std_, u.shape).copy(),
            )
        predictions = [gp.predict(u / self.f_max_hz) for gp in self.processes]
        mean = np.column_stack([p[0] for p in predictions]) + self.calibration.drift_
        return mean, np.column_stack([p[1] for p in predictions])

    def disturbance_mean(self, u: np.ndarray) -> np.ndarray:
        """The mean of `disturbance(u)` alone (what the controller needs, at a fraction of the cost)."""
        u = np.asarray(u, dtype=float)
        if u.ndim != 2 or u.shape[1] != 2:
            raise ValueError(f"u must have shape (n, 2), got {u.shape}")
        if self.processes is None:
            return np.broadcast_to(self.calibration.drift_, u.shape).copy()
        scaled = u / self.f_max_hz
        return np.column_stack([gp.predict_mean(scaled) for gp in self.processes]) + self.calibration.drift_

    def predict_velocity(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mean, std) each (n, 2) of the stage velocity for commands u (n, 2)."""
        mean, std = self.disturbance(u)
        return np.asarray(u, dtype=float) @ self.gain_matrix.T + mean, std

    # ---- files -------------------------------------------------------------------------

    def save(self, path: str | Path) -> None:
        arrays = {
            "gain_matrix": self.gain_matrix,
            "drift": self.calibration.drift_,
            "residual_std": self.calibration.residual_std_,
            "training_u": self.training_u,
            "training_velocity": self.training_velocity,
        }
        hyperparameters = {}
        for axis, gp in zip(AXES, self.processes or ()):
            arrays.update(
                {
                    f"gp_{axis}_inputs": gp.inputs_,
                    f"gp_{axis}_targets": gp.targets_,
                    f"gp_{axis}_counts": gp.counts_,
                }
            )
            hyperparameters[axis] = {
                "constant": gp.constant_,
                "length_scale": gp.length_scale_,
                "noise_level": gp.noise_level_,
                "std_scale": gp.std_scale_,
            }
        header = {
            "velocity_unit": self.velocity_unit,
            "f_max_hz": self.f_max_hz,
            "lag_s": self.lag_s,
            "has_gp": self.has_gp,
            "kernel": "C * (RBF(length_scale) + noise_level * White)",
            "gp_inputs": "u / f_max_hz",
            "hyperparameters": hyperparameters,
            "calibration": self.calibration.summary(),
            "metadata": self.metadata,
        }
        write_archive(path, FORMAT, VERSION, header, arrays)

    @classmethod
    def load(cls, path: str | Path) -> CellbotModel:
        header, arrays = read_archive(path, FORMAT, VERSION, "refit it with `cellbot learn fit`")
        try:
            calibration = ActuationCalibration()
            calibration.gain_matrix_ = arrays["gain_matrix"]
            calibration.drift_ = arrays["drift"]
            calibration.residual_std_ = arrays["residual_std"]
            processes = None
            if header["has_gp"]:
                processes = tuple(
                    _load_process(header["hyperparameters"][axis], arrays, axis) for axis in AXES
                )
            return cls(
                calibration,
                header["velocity_unit"],
                header["f_max_hz"],
                lag_s=header["lag_s"],
                processes=processes,
                training_u=arrays["training_u"],
                training_velocity=arrays["training_velocity"],
                metadata=header.get("metadata", {}),
            )
        except KeyError as exc:
            raise DataError(f"{path}: model file lacks {exc}; refit it with `cellbot learn fit`") from None


def _estimated_lag(dataset: Dataset, max_lag_s: float, fallback_lag_s: float | None) -> float:
    try:
        return estimate_lag(dataset, max_lag_s)
    except DataError as exc:
        if fallback_lag_s is None:
            raise
        log_warning(f"{exc}; using the rig's lag of {fallback_lag_s:g} s ([control] fallback_lag_s)")
        return float(fallback_lag_s)


def _load_process(hyperparameters: dict, arrays: dict, axis: str) -> BinnedGaussianProcess:
    gp = BinnedGaussianProcess()
    gp.set_hyperparameters(
        hyperparameters["constant"],
        hyperparameters["length_scale"],
        hyperparameters["noise_level"],
        hyperparameters.get("std_scale", 1.0),
    )  # added within v1
    return gp.condition(
        arrays[f"gp_{axis}_inputs"], arrays[f"gp_{axis}_targets"], arrays[f"gp_{axis}_counts"]
    )
