"""How well a model predicts measured velocity: errors, linear baseline, band coverage.

`evaluate` scores a model on a dataset (paired with the model's lag).
`cross_validate` refits on all but one group and scores the held-out group,
pooling the held-out errors; `sweep_cycles` gives the natural groups of a
circular training run (one heading sweep at one frequency each), so that a
held-out cycle's neighbours in time are never in the training set.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..errors import DataError
from .dataset import Dataset
from .lag import align_commands
from .model import AXES, CellbotModel


def sweep_cycles(dataset: Dataset) -> np.ndarray:
    """(n,) cycle index: a new cycle starts at a new segment, frequency change or heading wrap."""
    wrapped = np.abs(np.diff(dataset.heading_rad)) > np.pi
    new = np.ones(len(dataset), dtype=bool)
    new[1:] = wrapped | (np.diff(dataset.frequency_hz) != 0) | (np.diff(dataset.segment) != 0)
    return np.cumsum(new) - 1


def evaluate(model: CellbotModel, dataset: Dataset) -> dict:
    """Metrics of `model` on `dataset`, in the dataset's velocity unit (see `score`)."""
    if dataset.velocity_unit != model.velocity_unit:
        raise DataError(
            f"the dataset's velocity is in {dataset.velocity_unit} but the model's in "
            f"{model.velocity_unit}; import the data with the scale the model was trained on"
        )
    aligned = align_commands(dataset, model.lag_s)
    if len(aligned) == 0:
        raise DataError(f"no samples left after pairing with the model's lag of {model.lag_s} s")
    u = aligned.command
    mean, std = model.predict_velocity(u)
    return score(aligned.velocity, mean, std, model.linear_only().predict_velocity(u)[0], model.velocity_unit)


def score(
    velocity: np.ndarray, mean: np.ndarray, std: np.ndarray, linear_mean: np.ndarray, unit: str
) -> dict:
    """n, mae / linear_mae per axis, and the fraction of errors within 1 and 2 predicted std.

    within_Nsigma pools both axes (each sample contributes its x and y error).
    """
    error = np.abs(velocity - mean)
    z = error / std

    def per_axis(values: np.ndarray) -> dict[str, float]:
        return {axis: float(values[:, i].mean()) for i, axis in enumerate(AXES)}

    return {
        "n": int(len(velocity)),
        "velocity_unit": unit,
        "mae": per_axis(error),
        "linear_mae": per_axis(np.abs(velocity - linear_mean)),
        "within_1sigma": float(np.mean(z <= 1)),
        "within_2sigma": float(np.mean(z <= 2)),
        "within_1sigma_axis": per_axis(z <= 1),
        "within_2sigma_axis": per_axis(z <= 2),
    }


def cross_validate(dataset: Dataset, groups: np.ndarray, fit: Callable[[Dataset], CellbotModel]) -> dict:
    """Pooled held-out metrics: for each group, fit on the others and predict it."""
    groups = np.asarray(groups)
    if len(np.unique(groups)) < 2:
        raise DataError("cross-validation needs at least two groups (sweep cycles)")
    parts = []
    for group in np.unique(groups):
        model = fit(dataset.subset(groups != group))
        held_out = align_commands(dataset.subset(groups == group), model.lag_s)
        if len(held_out) == 0:
            continue
        u = held_out.command
        mean, std = model.predict_velocity(u)
        parts.append((held_out.velocity, mean, std, model.linear_only().predict_velocity(u)[0]))
    velocity, mean, std, linear_mean = (np.concatenate(column) for column in zip(*parts))
    result = score(velocity, mean, std, linear_mean, dataset.velocity_unit)
    result["folds"] = len(parts)
    return result
