"""A drawn scenario on which the default controller once ran away: seed 1's scenario 17 of the quick
campaign (a flow of 6.8 um/s against a path of 6.2 um/s, the step-out near f_max) with the model its
iterative training fitted. At the limit and behind, the previous plan and one start kept a heading
that fell further behind (in the campaign 4.7 um mean error, naive 1.76 um; with the schedule that waits
for the dead time, 1.9-10.5 um at six seeds, over 2.8 at five): every start is refined there now
(1.50-1.88 um at the same six)."""

from pathlib import Path

import numpy as np
import pytest

from cellbot.control.controller import MpcController
from cellbot.rig import load_rig
from cellbot.sim.scenario import load
from cellbot.workflow.jobs import LocalExecutor
from cellbot.workflow.lockstep import LockstepRig
from cellbot.workflow.steps import PathSpec, track

pytestmark = pytest.mark.slow

CASE = Path(__file__).resolve().parents[1] / "data" / "campaign_case"


def _mean_error(tmp_path) -> float:
    rig, scenario = load_rig(), load(CASE / "scenario.toml")
    path = PathSpec(size_um=49.91857273906529, speed_um_s=6.232827049512461)
    with LockstepRig(rig, scenario, seed=scenario.seed + 3) as session:
        track(LocalExecutor(session, rig), CASE / "model.npz", "gp_tabulated", path, tmp_path / "t.npz")
    run = np.load(tmp_path / "t.npz")
    return float(np.mean(np.hypot(*(run["position_um"] - run["reference_um"]).T)))


def test_behind_at_the_limit_every_start_is_refined_and_the_cellbot_keeps_up(tmp_path):
    assert _mean_error(tmp_path) < 2.5  # measured 1.50 (1.50-1.88 at six seeds)


def test_without_that_the_same_run_falls_behind(tmp_path, monkeypatch):
    saturated = MpcController._saturated
    monkeypatch.setattr(
        MpcController, "_saturated", lambda self, solution, behind: saturated(self, solution, False)
    )
    assert _mean_error(tmp_path) > 3.5  # measured 10.5 (1.9-10.5 at six seeds, over 2.8 at five)
