"""The short workflow through `cellbot up` on the simulated clock (`[supervisor] clock = "simulated"`).

The supervisor, the simulator (Python firmware) and every node on the control path run in lockstep on
the simulator's time (cellbot.bus.clock, docs/simulated-clock.md), so how the run goes is up to the
simulation alone: no period loses its frame and a run of n periods spans exactly n - 1 control periods,
however loaded the machine. The real firmware in simavr on the simulated clock: test_up_simulated.py;
the real-time SIL test on the wall clock, with the real firmware: test_workflow_live.py (kept apart so
that `make test` stays under its time budget).
"""

import time

import numpy as np
import pytest

from cellbot.workflow.bus_session import BusExecutor
from cellbot.workflow.steps import PathSpec, collect_circular, fit_model, track

from .conftest import simulated_rig_up, wait_for

CAMERA = dict(width_px=1024, height_px=1024, stage_origin_x_px=512.0, stage_origin_y_px=512.0)
PHYSICS = dict(flow_x_um_s=5.0, flow_y_um_s=-3.0, start_x_um=-60.0, start_y_um=40.0)
SWEEPS, STEPS_PER_SWEEP = 1, 40
PATH = PathSpec("circle", size_um=10.0, speed_um_s=8.0)

pytestmark = pytest.mark.slow


def test_short_workflow_through_up_on_the_simulated_clock(tmp_path):
    firmware, clock = "python", "simulated"
    # zenoh's liveliness stays on wall time: in lockstep the nodes keep a loaded machine's CPU busy,
    # and a client token once vanished for a moment at the default 1 s (the job then fails). The
    # recorder stays on the wall clock too, and at load 8 on 2 cores it was once silent for 500 ms.
    extra = {
        "control": {"f_max_hz": 2.0},
        "supervisor": {"clock": clock},
        "bus": {"lease_ms": 5000},
        "safety": {"node_silent_ms": 2000},
    }
    with simulated_rig_up(tmp_path, firmware=firmware, camera=CAMERA, physics=PHYSICS, extra=extra) as rig:
        with BusExecutor(rig) as executor:
            wait_for(
                lambda: executor.bus.request("controller/job", b"{}", timeout_s=1.0), 90, "the controller"
            )
            started = time.monotonic()
            training, dataset = collect_circular(
                executor, tmp_path / "circular.npz", sweeps=SWEEPS, steps_per_sweep=STEPS_PER_SWEEP
            )
            model = fit_model([dataset], rig)
            model.save(tmp_path / "model.npz")
            tracked, metrics = track(
                executor, tmp_path / "model.npz", "gp_along_horizon", PATH, tmp_path / "t.npz"
            )
            wall_s = time.monotonic() - started
    runs = [training, tracked]
    # the controller holds the clock between jobs: the GP fit's wall time passed in no simulated time
    between_s = tracked.array("time_s")[0] - training.array("time_s")[-1]
    assert between_s < 0.5, f"{between_s:.1f} s of simulated time passed between the two jobs"
    simulated_s = sum(len(run) * rig.control.dt_s for run in runs)
    print(
        f"\n{firmware} firmware, {clock} clock: {simulated_s:.1f} s of control periods in {wall_s:.1f} s of wall time"
    )
    assert model.has_gp and metrics.samples == len(tracked) > 50
    for run in runs:
        assert np.all(run.array("found") == 1.0)  # no period lost its frame
        # the periods keep the control period's grid exactly: the simulation's time, not the wall's
        steps = np.diff(run.array("time_s"))
        assert np.abs(steps - rig.control.dt_s).max() < 1e-9, f"periods off the grid: {steps}"
