"""Drawn scenarios on which the default controller once fell far behind, each with a model the campaign fitted
(tests/data/README.md).

Seed 1's scenario 17 (a flow of 6.8 um/s against a path of 6.2 um/s, the step-out near f_max), with its
iterative training's model: at the limit and behind, the previous plan and one start kept a heading that
fell further behind (in the campaign 4.7 um mean error, naive 1.76 um; with the schedule that waits for
the dead time, 1.9-10.5 um at six seeds, over 2.8 at five). Every start is refined there now (1.50-1.88 um
at the same six).

Seed 5's scenario 3 (a coil L/R of 19 ms takes the step-out to about 4.5 Hz; its model's speed peaks at
3.9 Hz), with its circular training's model: the sequential QPs, from starts at f_max or at the model's
step-out alike, settled at f_max, where the model itself says the cellbot is slower (a plan there cost
332 under the model, a constant one at 4 Hz 198), and the cellbot fell 15 um behind (2.5-8.4 um mean
error at three seeds, naive 1.16 um).

Seed 4's scenario 7 (a coil L/R of 17 ms, the step-out near f_max; its model's speed peaks at 4 Hz), with its
circular training's model: once at the limit, the sequential QPs, linearised past the model's step-out,
stayed at f_max with the heading thrown from side to side for the rest of the run (1.06-1.30 um mean error
at four seeds, naive 1.08-1.12 um). Whether a run gets there depends on its noise: with the tracker that
takes the best blob near the last position, noise seed 2 (the test's before) no longer does, so the case
is run at noise seeds 1-8 (without the grid 0.60-1.28 um, mean 0.96; with it 0.60-0.69).

At the limit the cheapest constant plan on a grid of frequencies and headings is a candidate and a start
now (MpcController._cheapest_constant_plan)."""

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

DATA = Path(__file__).resolve().parents[1] / "data"
# case: (folder, path size um, path speed um/s, seed offset)
S1_17 = ("campaign_s1_17", 49.91857273906529, 6.232827049512461, 3)
S5_3 = ("campaign_s5_3", 72.59574319289838, 9.064295852714912, 4)
S4_7 = ("campaign_s4_7", 120.27413602786834, 15.017414306090112, 2)


def _mean_error(case, tmp_path) -> float:
    folder, size, speed, offset = case
    rig, scenario = load_rig(), load(DATA / folder / "scenario.toml")
    with LockstepRig(rig, scenario, seed=scenario.seed + offset) as session:
        executor = LocalExecutor(session, rig)
        path = PathSpec(size_um=size, speed_um_s=speed)
        track(
            executor,
            DATA / folder / "model.npz",
            "gp_tabulated",
            path,
            tmp_path / "t.npz",
            allow_infeasible=True,
        )
    run = np.load(tmp_path / "t.npz")
    return float(np.mean(np.hypot(*(run["position_um"] - run["reference_um"]).T)))


def test_behind_at_the_limit_every_start_is_refined_and_the_cellbot_keeps_up(tmp_path):
    assert _mean_error(S1_17, tmp_path) < 2.5  # measured 1.40


def test_without_that_the_same_run_falls_behind(tmp_path, monkeypatch):
    saturated = MpcController._saturated
    monkeypatch.setattr(
        MpcController, "_saturated", lambda self, solution, behind: saturated(self, solution, False)
    )
    assert _mean_error(S1_17, tmp_path) > 3.5  # measured 10.5


def without_constant_plans(monkeypatch):
    monkeypatch.setattr(MpcController, "_cheapest_constant_plan", lambda self, p0, refs: None)


def test_at_the_limit_of_a_model_that_steps_out_the_cheapest_constant_plan_is_a_candidate(tmp_path):
    assert _mean_error(S5_3, tmp_path) < 1.8  # measured 0.71


def test_without_it_the_same_run_falls_behind(tmp_path, monkeypatch):
    without_constant_plans(monkeypatch)
    assert _mean_error(S5_3, tmp_path) > 4.0  # measured 8.4


def _at_noise_seeds(case, tmp_path) -> list[float]:
    """The case's mean error at noise seeds 1-8: whether a run reaches the limit past the step-out at all
    depends on its noise (and on how the tracker saw it), so one seed cannot show what the grid does."""
    return [_mean_error((*case[:3], offset), tmp_path) for offset in range(1, 9)]


def test_at_the_limit_past_a_step_out_the_cheapest_constant_plan_is_refined(tmp_path):
    assert max(_at_noise_seeds(S4_7, tmp_path)) < 0.95  # measured 0.60-0.69


def test_without_it_the_same_runs_stay_at_f_max(tmp_path, monkeypatch):
    without_constant_plans(monkeypatch)
    errors = _at_noise_seeds(S4_7, tmp_path)
    assert np.mean(errors) > 0.85 and max(errors) > 1.1  # measured 0.96, 0.60-1.28 (3 of 8 over 1.1)
