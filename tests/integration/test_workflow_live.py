"""The paper's workflow, shortened, through the live multi-process stack with the real firmware.

`cellbot up` on a simulated rig whose firmware is the real ELF in simavr: the
supervisor starts `cellbot sim --firmware avr` and every node; this test is the
user's `cellbot collect / learn fit / track --live`: jobs run in the controller
node, the run logs come back through the file system. Real time, so the run is
short (two frequencies, one sweep, a small circle, each controller twice) and the
deadlines generous.
"""

import time

import numpy as np
import pytest

from cellbot.sim.avr_firmware import FIRMWARE_PATH, HARNESS_PATH
from cellbot.workflow.bus_session import BusExecutor
from cellbot.workflow.jobs import path_schedule
from cellbot.workflow.steps import PathSpec, collect_circular, fit_model, track

from .conftest import simulated_rig_up, wait_for

pytestmark = [
    pytest.mark.simavr,
    pytest.mark.slow,
    pytest.mark.realtime,
    pytest.mark.skipif(
        not (FIRMWARE_PATH.exists() and HARNESS_PATH.exists()),
        reason="firmware ELF or simavr harness not built (make firmware harness)",
    ),
]
CAMERA = dict(width_px=1024, height_px=1024, stage_origin_x_px=512.0, stage_origin_y_px=512.0)
# A steady flow of about half the top speed at the rig's 2 Hz, so the learned disturbance matters more
# than the noise of a short real-time run; the cellbot starts upstream so that the flow keeps it in view.
PHYSICS = dict(flow_x_um_s=5.0, flow_y_um_s=-3.0, start_x_um=-60.0, start_y_um=40.0)
# A path the cellbot can follow everywhere against that flow (`cellbot track`'s feasibility check). At
# 8 um/s on a 20 um circle 30 % of it was too fast: both controllers fell 4-5 um behind upwind, and how
# soon they caught up decided the comparison (the GP-MPC lost it 1 run in 4). Here, 3 runs of each,
# every GP-MPC run beat every naive one: mean error 0.48-0.61 um against 0.75-0.81 um (lockstep:
# 0.34-0.39 against 0.64-0.70).
PATH = PathSpec("circle", size_um=12.0, speed_um_s=5.0)


@pytest.fixture
def live_rig(tmp_path):
    # Real time on a shared machine: simavr starved of CPU answers late, so the rig's own deadlines
    # (not the SPEC's) are generous here; the workflow is the point, not the reply pace.
    extra = {
        "control": {"f_max_hz": 2.0},
        "serial": {"reply_timeout_ms": 250},
        "safety": {"node_silent_ms": 2000},
    }
    with simulated_rig_up(tmp_path, firmware="avr", camera=CAMERA, physics=PHYSICS, extra=extra) as rig:
        yield rig


def test_short_workflow_gp_mpc_tracks_better_than_naive(live_rig, tmp_path):
    started = time.monotonic()
    with BusExecutor(live_rig) as executor:
        wait_for(
            lambda: executor.bus.request("controller/job", b"{}", timeout_s=1.0), 90, "the controller node"
        )
        _, dataset = collect_circular(executor, tmp_path / "circular.npz", sweeps=1, steps_per_sweep=90)
        model = fit_model([dataset], live_rig)
        model.save(tmp_path / "model.npz")
        schedule = path_schedule(
            PATH.build(np.zeros(2)).points_um, PATH.speed_um_s, model, live_rig.control.f_max_hz
        )
        assert schedule.problem is None, f"the comparison needs a path the cellbot can follow: {schedule}"
        # alternate the two controllers, twice each, so that a slow change in machine load
        # (real time: the pipeline's latency varies with it) weighs on both alike
        runs = {"none": [], "gp_along_horizon": []}
        for k in range(2):
            for mode in runs:
                runs[mode].append(
                    track(executor, tmp_path / "model.npz", mode, PATH, tmp_path / f"{mode}{k}.npz")[1]
                )
    naive, gp = ([round(m.mean_error_um, 2) for m in runs[mode]] for mode in runs)
    print(
        f"\nlive workflow in {time.monotonic() - started:.0f} s: {len(dataset)} training samples; "
        f"mean error naive {naive} um, GP-MPC {gp} um"
    )
    assert len(dataset) > 150 and model.has_gp
    assert all(m.samples > 100 for mode in runs for m in runs[mode])
    assert sum(gp) < sum(naive)
