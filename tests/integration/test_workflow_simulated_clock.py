"""The short workflow through `cellbot up` on the simulated clock (`[supervisor] clock = "simulated"`).

The supervisor, the simulator (with the Python firmware, or the real one in simavr) and every node on the control path run in lockstep on the simulator's
time (cellbot.bus.clock, docs/simulated-clock.md), so how the run goes is up to the simulation alone:
no period loses its frame and a run of n periods spans exactly n - 1 control periods, however loaded
the machine. On the wall clock (the `wall` case, run by `make test-load` with the other real-time
tests) the same workflow runs with no such promise; test_workflow_live.py is the real-time SIL test
with the real firmware.
"""

import time

import numpy as np
import pytest

from cellbot.sim.avr_firmware import FIRMWARE_PATH, HARNESS_PATH
from cellbot.workflow.bus_session import BusExecutor
from cellbot.workflow.steps import PathSpec, collect_circular, fit_model, track

from .conftest import simulated_rig_up, wait_for

CAMERA = dict(width_px=1024, height_px=1024, stage_origin_x_px=512.0, stage_origin_y_px=512.0)
PHYSICS = dict(flow_x_um_s=5.0, flow_y_um_s=-3.0, start_x_um=-60.0, start_y_um=40.0)
SWEEPS, STEPS_PER_SWEEP = 1, 40
PATH = PathSpec("circle", size_um=10.0, speed_um_s=8.0)

pytestmark = pytest.mark.slow


AVR = pytest.mark.skipif(
    not (FIRMWARE_PATH.exists() and HARNESS_PATH.exists()),
    reason="firmware ELF or simavr harness not built (make firmware harness)",
)


@pytest.mark.parametrize(
    "firmware, clock",
    [
        ("python", "simulated"),
        pytest.param("avr", "simulated", marks=[pytest.mark.simavr, AVR]),
        pytest.param("python", "wall", marks=pytest.mark.realtime),
    ],
)
def test_short_workflow_through_up(tmp_path, firmware, clock):
    extra = {"control": {"f_max_hz": 2.0}, "supervisor": {"clock": clock}}
    if clock == "simulated":
        # zenoh's liveliness stays on wall time: in lockstep the nodes keep a loaded machine's CPU busy,
        # and a client token once vanished for a moment at the default 1 s (the job then fails)
        extra["bus"] = {"lease_ms": 5000}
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
    simulated_s = sum(len(run) * rig.control.dt_s for run in runs)
    print(
        f"\n{firmware} firmware, {clock} clock: {simulated_s:.1f} s of control periods in {wall_s:.1f} s of wall time"
    )
    assert model.has_gp and metrics.samples == len(tracked) > 50
    if clock == "simulated":
        for run in runs:
            assert np.all(run.array("found") == 1.0)  # no period lost its frame
            # the periods keep the control period's grid exactly: the simulation's time, not the wall's
            t = run.array("time_s")
            assert t[-1] - t[0] == pytest.approx((len(run) - 1) * rig.control.dt_s, rel=0, abs=1e-9)
