"""`cellbot demo`: the paper's whole workflow on the simulated rig, with a report.

circular training -> calibration + GP fit -> track the lemniscate with the
naive MPC, the paper's GP-MPC and the GP-along-horizon MPC -> one round of
iterative training -> track again -> report. Every artefact (datasets, models,
run logs) is written into the output folder as soon as it exists.

This module is a composition root: it is where the simulator and the host
meet, in lockstep (cellbot.sim.lockstep).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..rig import RigConfig
from . import steps
from .report import ExperimentRecord, write_report

# Controllers compared, by report label: (MPC mode, model stage)
CONTROLLERS = {
    "naive": ("none", "linear"),
    "gp_mpc": ("gp_constant", "circular"),
    "gp_along_horizon": ("gp_along_horizon", "circular"),
}


@dataclass
class DemoSettings:
    out: Path = Path("out/demo")
    scenario: str = ""  # scenario file or shipped name; empty: the default scenario
    firmware: str = "python"
    seed: int | None = None  # None: the scenario's seed
    path: steps.PathSpec = steps.PathSpec(speed_um_s=15.0)
    sweeps: int = 3  # circular training: heading sweeps per frequency
    steps_per_sweep: int = 160


# progress(stage_name) -> on_period(k, total) callback, or None for no progress display
ProgressFactory = Callable[[str], Callable[[int, int], None] | None]


def run_demo(rig: RigConfig, settings: DemoSettings, *, progress: ProgressFactory = lambda name: None) -> dict:
    from ..sim.lockstep import LockstepRig
    from ..sim.scenario import load, load_default

    scenario = load(settings.scenario) if settings.scenario else load_default()
    out = settings.out
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}

    def session(offset: int):
        seed = (scenario.seed if settings.seed is None else settings.seed) + offset
        return LockstepRig(rig, scenario, firmware=settings.firmware, seed=seed)

    started = time.perf_counter()
    with session(0) as rig_session:
        _, circular = steps.collect_circular(
            rig_session, rig, out / "circular.npz", sweeps=settings.sweeps, steps_per_sweep=settings.steps_per_sweep,
            on_period=progress("circular training"))  # fmt: skip
    timings["collect_s"] = time.perf_counter() - started

    started = time.perf_counter()
    model = steps.fit_model([circular], rig)
    model.save(out / "model_circular.npz")
    models = {"linear": model.linear_only(), "circular": model}
    timings["fit_s"] = time.perf_counter() - started

    runs = {}
    for label, (mode, stage) in CONTROLLERS.items():
        started = time.perf_counter()
        with session(1) as rig_session:
            runs[label], _ = steps.track(rig_session, rig, models[stage], mode, settings.path, out / f"track_{label}.npz",
                                         on_period=progress(f"track: {label}"))
        timings[f"track_{label}_s"] = time.perf_counter() - started

    started = time.perf_counter()
    models["iterative"], added = steps.iterate(model, [runs["gp_mpc"]])
    models["iterative"].save(out / "model_iterative.npz")
    timings["iterate_s"] = time.perf_counter() - started

    with session(1) as rig_session:
        runs["gp_mpc_iterative"], _ = steps.track(
            rig_session, rig, models["iterative"], "gp_constant", settings.path, out / "track_gp_mpc_iterative.npz",
            on_period=progress("track: gp_mpc after iterative training"))

    # Held-out data for every model: a run none of them was trained on.
    with session(2) as rig_session:
        held_out, _ = steps.track(rig_session, rig, models["iterative"], "gp_constant", settings.path,
                                  out / "heldout.npz", on_period=progress("held-out run"))

    record = ExperimentRecord(
        dt_s=rig.control.dt_s,
        runs=runs,
        models={"circular": models["circular"], "iterative": models["iterative"]},
        evaluation=held_out.to_dataset(),
        context={"scenario": scenario.name, "firmware": settings.firmware,
                 "seed": scenario.seed if settings.seed is None else settings.seed,
                 "path": settings.path.name, "path_speed_um_s": settings.path.speed_um_s,
                 "path_size_um": settings.path.size_um, "circular_samples": len(circular),
                 "iterative_samples_added": added, "rig": rig.name,
                 **{k: round(v, 2) for k, v in timings.items()}},  # fmt: skip
    )
    return write_report(record, out / "report")
