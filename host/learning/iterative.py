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

The run also corrects the lag. Its command changes every period, so it pins the lag down
far better than the slow sweeps (on a 50-scenario campaign: within 0.042 s of the
simulated latency everywhere, against 0.146 s from the sweeps); a run paired with a lag
0.05-0.15 s off showed 3-5x the least squared residual, and a model refitted on it
predicted the bot at half its speed and ran away on 2 of 50 rigs. The run's own lag is
taken when it explains the run better than the model's by `LAG_MARGIN` (a run that
cannot tell, such as sweeps at one frequency, keeps the model's).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..errors import DataError
from .dataset import Dataset
from .gaussian_process import BinnedGaussianProcess
from .lag import align_commands, lag_costs
from .model import CellbotModel

MIN_DISTANCE = 0.0  # GP input units: add every sample not at a training command
LAG_MARGIN = 0.05  # the run's lag replaces the model's when its residual is this much smaller
MAX_RUN_LAG_S = 1.0


def novel_samples(
    model: CellbotModel, dataset: Dataset, min_distance: float = MIN_DISTANCE, lag_s: float | None = None
) -> Dataset:
    """The samples of `dataset` (paired with lag_s, default the model's) whose command lies farther than
    min_distance from every command the model was trained on."""
    if dataset.velocity_unit != model.velocity_unit:
        raise DataError(
            f"the run's velocity is in {dataset.velocity_unit} but the model's in {model.velocity_unit}"
        )
    aligned = align_commands(dataset, model.lag_s if lag_s is None else lag_s)
    tree = cKDTree(model.training_u / model.f_max_hz)
    distance, _ = tree.query(aligned.command / model.f_max_hz)
    return aligned.subset(np.asarray(distance > min_distance))


def refine(
    model: CellbotModel, dataset: Dataset, *, min_distance: float = MIN_DISTANCE
) -> tuple[CellbotModel, int]:
    """(model refitted on its data plus the run's new samples, number of samples added); the calibration
    stays the model's, the lag becomes the run's where the run shows it (see the module docstring)."""
    lag_s = run_lag(model, dataset)
    new = novel_samples(model, dataset, min_distance, lag_s)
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
        lag_s=lag_s,
        gaussian_process=BinnedGaussianProcess() if model.has_gp else None,
        metadata=metadata,
        calibration=model.calibration,
    )
    return refined.calibrate_sigma(dataset), len(new)


def run_lag(model: CellbotModel, dataset: Dataset) -> float:
    """The lag the run shows, if it explains the run better than the model's lag by LAG_MARGIN, else the
    model's (also when the run is too fragmented to tell)."""
    try:
        lags, costs = lag_costs(dataset, MAX_RUN_LAG_S)
    except DataError:
        return model.lag_s
    best = int(np.argmin(costs))
    at_model = costs[int(np.argmin(np.abs(lags - model.lag_s)))]
    return float(lags[best]) if costs[best] < (1 - LAG_MARGIN) * at_model else model.lag_s
