"""Iterative training: add what a tracking run saw that the training data did not, refit.

A circular training run covers only integer frequencies, in slow heading sweeps; the
controller then drives the bot into commands in between, and changes its command every
period, which the sweeps never do. The rule: every sample of the tracking run is added
(paired with the model's lag) unless its command lies within `min_distance` of a
training command in the GP's input space (u / f_max_hz). The default, 0, leaves out only
exact repeats of training commands (a run the model already learned from adds nothing),
so the run's commands between the frequencies fill the gaps, and its commands near
them add the closed-loop motion the sweeps miss. The GP averages them with the sweeps'
samples per bin, weighted by count. A positive `min_distance` keeps the older, stricter
rule (0.05: only commands the sweeps did not come near; on a 50-scenario campaign it
added a median 160 samples to about 800 and improved the held-out MAE by 3 %).

The calibration (gain and drift) stays the one circular training fitted, on a balanced
design over the whole frequency disk; the GPs are refitted, on the residual of that
calibration, over the old samples and the new. Refitted on the union, the least squares
let a tracking run's samples, clustered where the path drives the bot (near f_max, where
a cellbot may step out), pull the gain down by up to 60 % or flip a sign of it: a model
that predicted the held-out run as well but steered 5x worse. The run also calibrates the
model's sigma (CellbotModel.calibrate_sigma): it is the first data recorded the way the
model is used, under closed-loop control.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..errors import DataError
from .dataset import Dataset
from .gaussian_process import BinnedGaussianProcess
from .lag import align_commands
from .model import CellbotModel

MIN_DISTANCE = 0.0  # GP input units: add every sample not at a training command


def novel_samples(model: CellbotModel, dataset: Dataset, min_distance: float = MIN_DISTANCE) -> Dataset:
    """The samples of `dataset` (paired with the model's lag) whose command lies farther than min_distance
    from every command the model was trained on."""
    if dataset.velocity_unit != model.velocity_unit:
        raise DataError(
            f"the run's velocity is in {dataset.velocity_unit} but the model's in {model.velocity_unit}"
        )
    aligned = align_commands(dataset, model.lag_s)
    tree = cKDTree(model.training_u / model.f_max_hz)
    distance, _ = tree.query(aligned.command / model.f_max_hz)
    return aligned.subset(np.asarray(distance > min_distance))


def refine(
    model: CellbotModel, dataset: Dataset, *, min_distance: float = MIN_DISTANCE
) -> tuple[CellbotModel, int]:
    """(model refitted on its data plus the run's new samples, number of samples added); the calibration
    stays the model's (see the module docstring)."""
    new = novel_samples(model, dataset, min_distance)
    metadata = {
        **model.metadata,
        "sources": list(model.metadata.get("sources", []))
        + [s for s in dataset.metadata.get("sources", []) if s not in model.metadata.get("sources", [])],
    }
    refined = CellbotModel.from_samples(
        np.concatenate([model.training_u, new.command]),
        np.concatenate([model.training_velocity, new.velocity]),
        model.velocity_unit,
        model.f_max_hz,
        lag_s=model.lag_s,
        gaussian_process=BinnedGaussianProcess() if model.has_gp else None,
        metadata=metadata,
        calibration=model.calibration,
    )
    return refined.calibrate_sigma(dataset), len(new)
