"""Benchmarks of the learning core against scikit-learn run side by side (never run in tests).

Each `bench_<name>(quick) -> dict` returns measured figures. The data is the
lab's real circular-training recording (2400 samples). The scikit-learn
baseline uses the lab's settings (kernel C*RBF + C*White, 10 optimiser
restarts, all training points); `quick` gives it no restarts and holds out one
sweep cycle instead of three, because a single optimiser start already takes
tens of seconds at this size. Both fit the same residual targets on the same
inputs (u / f_max_hz), so the comparison is of the GP machinery alone.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np

from .dataset import Dataset
from .evaluation import sweep_cycles
from .lag import align_commands, estimate_lag
from .legacy import import_legacy
from .model import CellbotModel

LAB_FILE = Path(__file__).resolve().parents[2] / "tests" / "data" / "lab_circular_2400.npy"


def _lab() -> Dataset:
    return import_legacy(LAB_FILE, rig="lab")


def _sklearn_fit(x: np.ndarray, y: np.ndarray, restarts: int):
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    kernel = ConstantKernel() * RBF() + ConstantKernel() * WhiteKernel()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return GaussianProcessRegressor(kernel, n_restarts_optimizer=restarts, random_state=0).fit(x, y)


def bench_fit_and_heldout_mae(quick: bool) -> dict:
    """Fit time at ~2400 points and held-out MAE (whole sweep cycles held out): ours vs scikit-learn."""
    dataset = _lab()
    cycles = sweep_cycles(dataset)
    held_out_cycles = [7] if quick else [1, 7, 13]
    restarts = 0 if quick else 10
    errors: dict[str, list[float]] = {"ours": [], "sklearn": [], "linear": []}
    ours_s, theirs_s = [], []
    full_start = time.perf_counter()
    full_model = CellbotModel.fit(dataset)  # everything, lag estimate included, on all 2400 samples
    full_fit_s = time.perf_counter() - full_start
    lag = full_model.lag_s
    for cycle in held_out_cycles:
        train = dataset.subset(cycles != cycle)
        test = align_commands(dataset.subset(cycles == cycle), lag)
        start = time.perf_counter()
        model = CellbotModel.fit(train, lag_s=lag)
        ours_s.append(time.perf_counter() - start)
        u_train, v_train = model.training_u, model.training_velocity
        residual = v_train - model.calibration.predict(u_train)
        start = time.perf_counter()
        baseline = [_sklearn_fit(u_train / model.f_max_hz, residual[:, axis], restarts) for axis in range(2)]
        theirs_s.append(time.perf_counter() - start)
        linear = model.calibration.predict(test.command)
        sk_mean = linear + np.column_stack([gp.predict(test.command / model.f_max_hz) for gp in baseline])
        errors["ours"].append(np.abs(model.predict_velocity(test.command)[0] - test.velocity))
        errors["sklearn"].append(np.abs(sk_mean - test.velocity))
        errors["linear"].append(np.abs(linear - test.velocity))
    mae = {name: np.concatenate(e).mean(axis=0).round(3).tolist() for name, e in errors.items()}
    return {
        "n_train": len(u_train),
        "held_out_cycles": held_out_cycles,
        "sklearn_restarts": restarts,
        "fit_all_2400_s": round(full_fit_s, 3),
        "fit_ours_median_s": round(float(np.median(ours_s)), 3),
        "fit_sklearn_median_s": round(float(np.median(theirs_s)), 2),
        "fit_speedup": round(float(np.median(theirs_s) / np.median(ours_s)), 1),
        "heldout_mae_ours_xy": mae["ours"],
        "heldout_mae_sklearn_xy": mae["sklearn"],
        "heldout_mae_linear_xy": mae["linear"],
        "velocity_unit": dataset.velocity_unit,
    }


def bench_predict(quick: bool) -> dict:
    """Mean + std per point for both axes: one point per call and batched, ours vs scikit-learn."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    dataset = _lab()
    model = CellbotModel.fit(dataset, lag_s=estimate_lag(dataset))
    rng = np.random.default_rng(0)
    u = rng.uniform(-model.f_max_hz, model.f_max_hz, (2000, 2)) / np.sqrt(2)
    calls = 300 if quick else 3000

    def per_call_us(predict, batch: int, repeats: int) -> np.ndarray:
        times = np.empty(repeats)
        for i in range(repeats):
            rows = u[(i * batch) % (len(u) - batch) :][:batch]
            start = time.perf_counter()
            predict(rows)
            times[i] = (time.perf_counter() - start) / batch * 1e6
        return times

    single = per_call_us(model.predict_velocity, 1, calls)
    batch = per_call_us(model.predict_velocity, 1000, 10 if quick else 50)
    # scikit-learn conditioned on the same 2388 samples with our hyperparameters (no optimiser)
    residual = model.training_velocity - model.calibration.predict(model.training_u)
    reference = []
    for axis, gp in enumerate(model.processes or ()):
        kernel = ConstantKernel(gp.constant_) * (RBF(gp.length_scale_) + WhiteKernel(gp.noise_level_))
        reference.append(
            GaussianProcessRegressor(kernel, optimizer=None).fit(
                model.training_u / model.f_max_hz, residual[:, axis]
            )
        )

    def sk(rows: np.ndarray) -> list:
        return [r.predict(rows / model.f_max_hz, return_std=True) for r in reference]

    sk_single = per_call_us(sk, 1, max(calls // 10, 30))
    ours_mean, ours_std = model.disturbance(u[:500])
    sk_out = sk(u[:500])
    sk_mean = np.column_stack([m for m, _ in sk_out]) + model.calibration.drift_
    sk_std = np.column_stack([s for _, s in sk_out])
    return {
        "n_train": len(model.training_u),
        "n_conditioning": [len(gp.inputs_) for gp in model.processes or ()],
        "single_median_us": round(float(np.median(single)), 1),
        "single_p99_us": round(float(np.percentile(single, 99)), 1),
        "batch1000_median_us_per_point": round(float(np.median(batch)), 1),
        "sklearn_single_median_us": round(float(np.median(sk_single)), 1),
        "sklearn_single_p99_us": round(float(np.percentile(sk_single, 99)), 1),
        "speedup_single": round(float(np.median(sk_single) / np.median(single)), 1),
        "max_abs_mean_diff_vs_sklearn_full": float(np.max(np.abs(ours_mean - sk_mean))),
        "max_abs_std_diff_vs_sklearn_full": float(np.max(np.abs(ours_std - sk_std))),
        "velocity_unit": dataset.velocity_unit,
    }


def bench_online_update(quick: bool) -> dict:
    """Cost of one guarded online update (both axes' GPs, outlier check, held-back checks and roll-backs
    included) against the alternative, conditioning the GPs afresh on every new sample."""
    from .gaussian_process import BinnedGaussianProcess
    from .online import OnlineLearner

    dataset = _lab()
    cycles = sweep_cycles(dataset)
    streamed = np.isin(cycles, [3, 9, 15])  # whole sweep cycles the model did not see, in time order
    lag = estimate_lag(dataset)
    model = CellbotModel.fit(dataset.subset(~streamed), lag_s=lag)
    stream = align_commands(dataset.subset(streamed), lag)
    learner = OnlineLearner(model)
    times = np.empty(len(stream))
    for i, (u, v) in enumerate(zip(stream.command, stream.velocity)):
        start = time.perf_counter()
        learner.learn(u, v)
        times[i] = time.perf_counter() - start
    refits = []
    for online in learner.online[: 1 if quick else 2]:
        gp = BinnedGaussianProcess()
        gp.set_hyperparameters(online.gp.constant_, online.gp.length_scale_, online.gp.noise_level_)
        state = online.state()
        for _ in range(3 if quick else 10):
            start = time.perf_counter()
            gp.condition(*state)
            refits.append(time.perf_counter() - start)
    refit_us = 2 * float(np.median(refits)) * 1e6  # both axes
    return {
        "samples": len(stream),
        "bins_after": [o.size for o in learner.online],
        "outcomes": dict(learner.counts),
        "update_median_us": round(float(np.median(times)) * 1e6, 1),
        "update_p99_us": round(float(np.percentile(times, 99)) * 1e6, 1),
        "update_max_us": round(float(times.max()) * 1e6, 1),
        "refit_both_axes_median_us": round(refit_us, 1),
        "refit_over_update_median": round(refit_us / (float(np.median(times)) * 1e6), 1),
    }
