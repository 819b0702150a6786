"""The README's main job in lockstep: the paper's workflow and its report, with the paper's margins.

On the default scenario GP-MPC must beat the naive MPC on the lemniscate by at least the
paper's margins (mean 2-norm error -14 %, maximum deviation -28 %): the GP-along-horizon
MPC does; the paper's GP-held-constant MPC must at least lower the mean error. Lockstep
simulation with fixed seeds: the same figures every run.
"""

import json

import pytest

from cellbot.rig import load_rig
from cellbot.workflow.demo import DemoSettings, run_demo

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    summary = run_demo(load_rig(), DemoSettings(out=out))
    return out, summary


def test_report_holds_every_table_and_figure(demo):
    out, summary = demo
    report = out / "report"
    assert json.loads((report / "summary.json").read_text()) == summary
    for name in (
        "report.md",
        "trajectories.png",
        "tracking_error.png",
        "velocity_circular.png",
        "velocity_iterative.png",
    ):
        assert (report / name).stat().st_size > 1000, name
    assert set(summary["tracking"]) == {
        "naive",
        "gp_mpc",
        "gp_along_horizon",
        "gp_tabulated",
        "contouring",
        "gp_tabulated_iterative",
        "online",
    }
    for metrics in summary["tracking"].values():
        assert (
            metrics["max_contour_error_um"] <= metrics["max_error_um"]
            and 0.5 < metrics["progress_rate"] < 1.1
        )
    assert set(summary["model_error"]) >= {"linear", "gp_circular", "gp_iterative", "gp_online"}
    for name in (
        "circular.npz",
        "model_circular.npz",
        "model_iterative.npz",
        "track_naive.npz",
        "heldout.npz",
        "track_online.npz",
        "track_online.model.npz",
    ):
        assert (out / name).exists(), name


def test_gp_mpc_beats_the_naive_mpc_by_the_papers_margins(demo):
    _, summary = demo
    along = summary["improvement_vs_naive"]["gp_along_horizon"]
    assert along["mean_error_pct"] <= -14 and along["max_error_pct"] <= -28
    assert summary["improvement_vs_naive"]["gp_mpc"]["mean_error_pct"] < 0
    assert summary["context"]["circular_samples"] >= 0.99 * summary["context"]["circular_periods"] - 1


def test_the_gp_predicts_held_out_velocity_better_than_the_linear_model(demo):
    _, summary = demo
    err = summary["model_error"]
    for axis in ("x", "y"):
        assert err["gp_iterative"][axis] < err["linear"][axis]
        assert err["gp_circular"][axis] < err["linear"][axis]
        assert err["gp_online"][axis] < err["linear"][axis]


def test_against_the_simulators_truth_the_gp_is_far_closer_than_the_measured_velocity_shows(demo):
    """A period's measured velocity is mostly Brownian motion and tracking noise; against the simulator's
    noise-free velocity at the same commands, the GP's error is a fraction of the linear model's."""
    _, summary = demo
    measured, truth = summary["model_error"], summary["model_error_vs_truth"]
    assert set(truth) == {"velocity_unit", "linear", "gp_circular", "gp_iterative", "gp_online"}
    for axis in ("x", "y"):
        for stage in ("gp_circular", "gp_iterative", "gp_online"):
            assert truth[stage][axis] < 0.6 * truth["linear"][axis]
            assert truth[stage][axis] < 0.5 * measured[stage][axis]


def test_the_online_controller_is_scored_on_its_second_lap(demo):
    _, summary = demo
    one_lap = summary["tracking"]["naive"]["samples"]
    assert abs(summary["tracking"]["online"]["samples"] - one_lap) <= 1
    # 166 of 420 here: the rest of the two laps' periods are refused, most as unsteady (a command that changed
    # by more than max_command_step_hz next to the sample's cause), the ones held back are not counted
    assert summary["context"]["online_samples_learned"] > 0.3 * one_lap


def test_a_run_a_guard_stops_is_kept_and_reported_and_the_workflow_goes_on(tmp_path, monkeypatch):
    """Iterative training that hands over a model of the other handedness (here: one learned on the default
    scenario, on mirrored coils): its tracking run and the held-out run are stopped by the runaway guard,
    field off. The workflow keeps them as far as they went, says so, and still reports every other run,
    instead of losing the scenario (a campaign then counted it as failed for every controller)."""
    from cellbot.learning.model import CellbotModel
    from cellbot.sim.scenario import load_default
    from cellbot.workflow import steps
    from cellbot.workflow.jobs import LocalExecutor
    from cellbot.workflow.lockstep import LockstepRig

    rig = load_rig()
    with LockstepRig(rig, load_default(), seed=3) as session:
        _, dataset = steps.collect_circular(
            LocalExecutor(session, rig), tmp_path / "d.npz", sweeps=1, steps_per_sweep=60
        )
    other_handedness = CellbotModel.fit(dataset, with_gp=False, f_max_hz=rig.control.f_max_hz)
    monkeypatch.setattr(steps, "iterate", lambda model, logs: (other_handedness, 0))
    settings = DemoSettings(
        out=tmp_path / "demo", scenario="mirrored_coils", sweeps=1, steps_per_sweep=60, controllers=()
    )
    summary = run_demo(rig, settings)
    tracking, default = summary["tracking"], summary["context"]["default_controller"]
    stopped = summary["context"]["stopped_runs"]
    assert set(stopped) == {f"{default}_iterative", "held_out"}, stopped
    assert all(reason.startswith("runaway") for reason in stopped.values())
    assert tracking[f"{default}_iterative"]["stopped"] == stopped[f"{default}_iterative"]
    assert {"naive", default, "online"} <= set(tracking) and "stopped" not in tracking[default]
    assert summary["improvement_vs_naive"][default]["mean_error_pct"] < 0  # the others' results stand
    assert "model_error" in summary  # the held-out run, as far as it went, still scores the models
