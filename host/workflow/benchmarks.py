"""Benchmarks of the workflow as it ships (collected by `cellbot bench`): the controller in the rig file's mode
with a model learned from real data, so the figure is what the default costs at the rig; and the lockstep rig
that `cellbot demo` and `cellbot campaign` run on, through the node code."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from cellbot import protocol

from ..control.command import FieldCommand
from ..control.config import MpcConfig
from ..control.controller import MpcController
from ..control.references import lemniscate
from ..learning.legacy import import_legacy
from ..learning.model import CellbotModel
from ..rig import load_rig


def bench_shipped_controller_step(quick: bool) -> dict:
    """The step of every mode, and of the shipped default (the simulated rig file's [control] mode), with a real
    model: calibration + GP fitted on the lab's circular-training recording, in its units (px, px/s)."""
    lab_file = Path(__file__).resolve().parents[2] / "tests" / "data" / "lab_circular_2400.npy"
    model = CellbotModel.fit(import_legacy(lab_file, rig="lab"))
    steps = 150 if quick else 600
    path, rng = lemniscate(150.0, 25.0), np.random.default_rng(1)
    out: dict = {
        "steps": steps,
        "gp_bins": [len(gp.inputs_) for gp in model.processes or ()],
        "default_mode": load_rig().control.mode,
    }
    for mode in ("none", "gp_constant", "gp_along_horizon", "gp_tabulated"):
        config = MpcConfig(rig=model.rig, mode=mode, velocity_unit=model.velocity_unit)
        controller = MpcController(config, model.linear_only() if mode == "none" else model)
        p, times = path.position(0.0) + [10.0, -5.0], []
        for k in range(steps):
            start = time.perf_counter()
            result = controller.step(p, path.horizon(0.1 * k, 0.1, 4))
            protocol.encode(result.command.to_message(), k & 0xFFFF)
            times.append(time.perf_counter() - start)
            u = result.command.control
            p = p + 0.1 * model.predict_velocity(u[None])[0][0] + rng.normal(scale=1.0, size=2)
        times_us = 1e6 * np.array(times)
        out.update(
            {
                f"{mode}_median_us": float(np.median(times_us)),
                f"{mode}_p99_us": float(np.percentile(times_us, 99)),
            }
        )
    for key in ("median_us", "p99_us"):
        out[f"default_{key}"] = out[f"{out['default_mode']}_{key}"]
    for mode in ("gp_along_horizon", "gp_tabulated"):
        out[f"{mode}_over_gp_constant_median"] = out[f"{mode}_median_us"] / out["gp_constant_median_us"]
    return out


def bench_lockstep_rig(quick: bool) -> dict:
    """The lockstep rig as demo and campaign run it (vision, estimator and link node code on the in-process
    bus, Python firmware emulator, physics, ROI frames) under a circular sweep: simulated s per wall s."""
    from .lockstep import LockstepRig

    rig = load_rig()
    periods = round((20.0 if quick else 120.0) / rig.control.dt_s)
    with LockstepRig(rig, seed=1) as session:  # the default scenario
        times = []
        start_s, started = session.time_s, time.perf_counter()
        for k in range(periods):
            tick = time.perf_counter()
            session.apply(FieldCommand(3.0, math.remainder(2 * math.pi * k / 160, 2 * math.pi), 0.8))
            session.tick()
            times.append(time.perf_counter() - tick)
        wall_s, simulated_s = time.perf_counter() - started, session.time_s - start_s
    times_us = 1e6 * np.array(times)
    return {
        "simulated_s": simulated_s,
        "dt_s": rig.control.dt_s,
        "roi_frames": {
            "times_real_time": simulated_s / wall_s,
            "period_median_us": float(np.median(times_us)),
            "period_p99_us": float(np.percentile(times_us, 99)),
        },
    }
