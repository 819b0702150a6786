"""The paper's whole workflow with a report; `cellbot demo` runs it on the simulated rig.

circular training -> calibration + GP fit -> track the lemniscate with the
naive MPC, the paper's GP-MPC, the GP-along-horizon MPC and path following
(contouring) -> one round of iterative training on the run of the rig file's
controller (its "default controller") -> track again with it -> the default
controller learning online for two laps (scored on the second) -> a held-out
run -> report. Every artefact
(datasets, models, run logs) is written into the output folder as soon as it
exists. `run_workflow` takes the rig as an executor factory, so the same
sequence runs in lockstep (`run_demo`, the composition root where simulator
and host meet) or through a live stack (the SIL test, a real rig).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import GuardStop
from ..learning.model import CellbotModel
from ..rig import RigConfig
from . import steps
from .experiment import online_model_path
from .jobs import Executor, LocalExecutor
from .report import ExperimentRecord, write_report
from .runlog import RunLog

# Controllers compared after circular training, by report label: MPC mode
CONTROLLERS = {
    "naive": "none",
    "gp_mpc": "gp_constant",
    "gp_along_horizon": "gp_along_horizon",
    "gp_tabulated": "gp_tabulated",
    "contouring": "contouring",
}  # path following: slows down instead of cutting across
# Not a controller of its own: the default controller steering by the simulator's own noise-free velocity
# (steps.oracle_model), so a campaign shows what no model could do better than (asked for by label).
ORACLE = "oracle"


def default_controller(rig: RigConfig) -> str:
    """The report label of the controller the rig file selects ([control] mode)."""
    return next(label for label, mode in CONTROLLERS.items() if mode == rig.control.mode)


@dataclass
class DemoSettings:
    out: Path = Path("out/demo")
    scenario: str = ""  # scenario file or shipped name; empty: the default scenario
    firmware: str = "python"
    seed: int | None = None  # None: the scenario's seed
    path: steps.PathSpec = field(default_factory=steps.PathSpec)
    sweeps: int = 3  # circular training: heading sweeps per frequency
    steps_per_sweep: int = 160
    controllers: tuple[str, ...] = tuple(CONTROLLERS)  # labels of CONTROLLERS to track with
    allow_infeasible: bool = False  # track even at a speed no direction reaches (JobSpec), to compare there


# progress(stage_name) -> on_period(k, total) callback, or None for no progress display
ProgressFactory = Callable[[str], Callable[[int, int], None] | None]


def run_demo(
    rig: RigConfig, settings: DemoSettings, *, progress: ProgressFactory = lambda name: None
) -> dict:
    """The workflow on the simulated rig in lockstep: each run on a fresh rig with its own seed."""
    from contextlib import contextmanager

    from ..sim.physics.motion import RollingMotion
    from ..sim.scenario import load, load_default
    from .lockstep import LockstepRig

    scenario = load(settings.scenario) if settings.scenario else load_default()
    seed = scenario.seed if settings.seed is None else settings.seed

    @contextmanager
    def executor(run: int):
        with LockstepRig(rig, scenario, firmware=settings.firmware, seed=seed + run) as session:
            yield LocalExecutor(session, rig)

    context = {"scenario": scenario.name, "firmware": settings.firmware, "seed": seed}
    motion = RollingMotion(scenario.physics)

    def true_velocity(u: np.ndarray) -> np.ndarray:
        f = np.hypot(u[:, 0], u[:, 1])
        return motion.commanded_velocity(
            np.arctan2(u[:, 1], u[:, 0]),
            f,
            rig.control.amplitude,
            coil_time_constant_s=scenario.rig.coil_time_constant_s,
        )

    return run_workflow(
        executor, rig, settings, progress=progress, context=context, true_velocity=true_velocity
    )


def run_workflow(
    executor: Callable[[int], AbstractContextManager[Executor]],
    rig: RigConfig,
    settings: DemoSettings,
    *,
    progress: ProgressFactory = lambda name: None,
    context: dict | None = None,
    true_velocity: Callable[[np.ndarray], np.ndarray] | None = None,
) -> dict:
    """Every step of the paper on the rig `executor(run)` opens (run 0: training, 1: tracking, 2: held out).
    true_velocity: a simulated rig's noise-free velocity at commands u (n, 2), to score the models on and
    for the ORACLE controller."""
    unknown = sorted(set(settings.controllers) - {*CONTROLLERS, ORACLE})
    if unknown:
        raise ValueError(
            f"unknown controller(s) {', '.join(unknown)}; choose from {', '.join([*CONTROLLERS, ORACLE])}"
        )
    if ORACLE in settings.controllers and true_velocity is None:
        raise ValueError(f"the {ORACLE} controller needs the simulator's true velocity: a simulated rig")
    out = settings.out
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}

    started = time.perf_counter()
    with executor(0) as ex:
        circular_log, circular = steps.collect_circular(
            ex,
            out / "circular.npz",
            sweeps=settings.sweeps,
            steps_per_sweep=settings.steps_per_sweep,
            on_period=progress("circular training"),
        )
    timings["collect_s"] = time.perf_counter() - started

    started = time.perf_counter()
    model = steps.fit_model([circular], rig)
    model.save(out / "model_circular.npz")
    timings["fit_s"] = time.perf_counter() - started

    default = default_controller(rig)
    if ORACLE in settings.controllers and true_velocity is not None:  # (refused above without it)
        steps.oracle_model(model, true_velocity).save(out / "model_oracle.npz")
    runs = {}
    for label in dict.fromkeys(("naive", *settings.controllers, default)):
        mode = rig.control.mode if label == ORACLE else CONTROLLERS[label]
        started = time.perf_counter()
        with executor(1) as ex:
            runs[label] = _kept_when_stopped(
                ex,
                out / ("model_oracle.npz" if label == ORACLE else "model_circular.npz"),
                mode,
                settings.path,
                out / f"track_{label}.npz",
                allow_infeasible=settings.allow_infeasible,
                on_period=progress(f"track: {label}"),
            )
        timings[f"track_{label}_s"] = time.perf_counter() - started

    started = time.perf_counter()
    iterative, added = steps.iterate(model, [runs[default]])
    iterative.save(out / "model_iterative.npz")
    timings["iterate_s"] = time.perf_counter() - started

    with executor(1) as ex:
        runs[f"{default}_iterative"] = _kept_when_stopped(
            ex,
            out / "model_iterative.npz",
            rig.control.mode,
            settings.path,
            out / f"track_{default}_iterative.npz",
            allow_infeasible=settings.allow_infeasible,
            on_period=progress(f"track: {default} after iterative training"),
        )
    # The rig's default controller learning online, two laps from the circular model; reported on the second
    # lap (`tracking.online`), with the model it leaves (`model_error.gp_online`).
    started = time.perf_counter()
    with executor(1) as ex:
        online_log = _kept_when_stopped(
            ex,
            out / "model_circular.npz",
            rig.control.mode,
            replace(settings.path, laps=2),
            out / "track_online.npz",
            online=True,
            allow_infeasible=settings.allow_infeasible,
            on_period=progress("track: online learning, two laps"),
        )
    runs["online"] = online_log.since(len(online_log) // 2)
    online_model = CellbotModel.load(online_model_path(out / "track_online.npz"))
    timings["track_online_s"] = time.perf_counter() - started

    # Held-out data for every model: a run none of them was trained on.
    with executor(2) as ex:
        held_out = _kept_when_stopped(
            ex,
            out / "model_iterative.npz",
            rig.control.mode,
            settings.path,
            out / "heldout.npz",
            allow_infeasible=settings.allow_infeasible,
            on_period=progress("held-out run"),
        )

    record = ExperimentRecord(
        runs=runs,
        models={"circular": model, "iterative": iterative, "online": online_model},
        evaluation=held_out.to_dataset(),
        true_velocity=true_velocity,
        context={
            **(context or {}),
            "rig": rig.name,
            "default_controller": default,
            "path": settings.path.name,
            "path_speed_um_s": settings.path.speed_um_s,
            "path_size_um": settings.path.size_um,
            "circular_samples": len(circular),
            "circular_periods": len(circular_log),
            "iterative_samples_added": added,
            "online_samples_learned": online_log.metadata["online"]["counts"].get("learned", 0),
            "stopped_runs": {
                label: log.metadata["stopped"]
                for label, log in {**runs, "online": online_log, "held_out": held_out}.items()
                if log.metadata.get("stopped")
            },
            **{k: round(v, 2) for k, v in timings.items()},
        },
    )
    return write_report(record, out / "report")


def _kept_when_stopped(executor: Executor, model_path: Path, mode: str, path, out: Path, **options) -> RunLog:
    """A tracking run; one a guard stopped (a runaway: the field went off) is kept as far as it went, its
    metadata saying why, so that one controller's failure costs the workflow none of the others' results."""
    try:
        return steps.track(executor, model_path, mode, path, out, **options)[0]
    except GuardStop:
        return RunLog.load(out)
