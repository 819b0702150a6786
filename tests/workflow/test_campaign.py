"""`cellbot campaign` in CI: a quick campaign over drawn scenarios, in worker processes and on a dask cluster.

The shipped default controller must beat the naive MPC on every scenario of the quick campaign
(lockstep, fixed seed: the same figures every run); any scenario reruns alone from what the
campaign saved, and a cluster gives the same figures as local workers.
"""

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cellbot.cli import main
from cellbot.rig import load_rig
from cellbot.sim.distribution import ScenarioDistribution
from cellbot.sim.scenario import load
from cellbot.workflow.campaign import CampaignSettings, run_campaign

pytestmark = pytest.mark.slow
SCENARIOS = 2


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign")
    argv = [
        "campaign",
        "--scenarios",
        str(SCENARIOS),
        "--seed",
        "1",
        "--quick",
        "--jobs",
        "2",
        "--controllers",
        "naive",
        "oracle",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    return out, json.loads((out / "campaign.json").read_text())


def test_the_oracle_steers_by_the_simulators_velocity_and_sets_the_floor_beside_the_default(campaign):
    """The default controller with the simulator's noise-free velocity for a model: it beats naive, and
    the learned default is not far above it (how much a better model could still give)."""
    out, c = campaign
    oracle, default = c["controllers"]["oracle"], c["controllers"][c["default_controller"]]
    assert oracle["scenarios"] == SCENARIOS and oracle["win_rate_vs_naive"] == 1.0
    assert oracle["mean_error_um"]["median"] <= 1.1 * default["mean_error_um"]["median"]
    assert (out / "runs" / "000" / "model_oracle.npz").exists()


def test_the_default_controller_beats_the_naive_mpc_on_every_scenario(campaign):
    _, c = campaign
    assert c["scenarios"] == SCENARIOS and c["failures"]["count"] == 0
    default = c["default_controller"]
    assert default == "gp_tabulated"  # what the shipped rig files select
    assert c["controllers"][default]["win_rate_vs_naive"] == 1.0
    for entry in c["per_scenario"]:
        assert entry["improvement_vs_naive"][default]["mean_error_pct"] < 0, entry["index"]
        assert entry["context"]["default_controller"] == default


def test_the_report_and_every_scenario_are_written(campaign):
    out, c = campaign
    report = (out / "report.md").read_text()
    assert "| naive |" in report and "beats naive" in report
    for name in ("change_vs_naive.png", "mean_error.png"):
        assert (out / name).stat().st_size > 1000
    stats = c["controllers"][c["default_controller"]]
    assert set(stats["mean_error_um"]) >= {"median", "p90", "worst"}
    assert 0 <= c["model"]["sigma_coverage"]["gp_circular"]["within_1sigma"]["median"] <= 1
    assert {"mae_vs_truth", "iterative_over_circular_mae_vs_truth"} <= set(c["model"])
    assert "against the simulator's truth" in report and "At the simulator's true positions" in report
    assert set(stats["true_position"]) >= {"mean_error_um", "max_error_um", "max_error_pct_vs_naive"}
    for entry in c["per_scenario"]:
        truth, measured = entry["model_error_vs_truth"], entry["model_error"]
        for axis in "xy":
            assert truth["gp_circular"][axis] < truth["linear"][axis] < measured["linear"][axis]
    distribution = ScenarioDistribution.load()
    for entry in c["per_scenario"]:
        draw = distribution.draw(1, entry["index"], load_rig().control.f_max_hz)
        assert load(entry["scenario_file"]) == draw.scenario  # saved as drawn
        assert f"--scenario {entry['scenario_file']}" in entry["rerun"] and "--quick" in entry["rerun"]
        assert "--oracle" in entry["rerun"]  # the campaign's controllers ask for it
        argv = shlex.split(entry["rerun"])  # the same run: speed and size at full precision
        assert float(argv[argv.index("--speed") + 1]) == entry["speed_um_s"]
        assert float(argv[argv.index("--size") + 1]) == entry["size_um"]
        assert (out / "runs" / f"{entry['index']:03d}" / "report" / "summary.json").exists()


def test_a_dask_cluster_runs_the_same_campaign(campaign, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, local = campaign
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        settings = CampaignSettings(
            out=tmp_path,
            scenarios=1,
            seed=1,
            controllers=("naive", "oracle"),
            quick=True,
            cluster=cluster.scheduler_address,
        )
        remote = run_campaign(settings, load_rig())
    assert remote["per_scenario"][0]["tracking"] == local["per_scenario"][0]["tracking"]


def test_bad_arguments_are_one_line_errors(capsys, tmp_path):
    assert main(["campaign", "--scenarios", "0", "--out", str(tmp_path)]) == 2
    assert "give at least 1" in capsys.readouterr().err
    assert main(["campaign", "--distribution", str(tmp_path / "none.toml"), "--out", str(tmp_path)]) == 2
    assert "cannot be read" in capsys.readouterr().err


def _children(pid: int) -> set[int]:
    """The live child processes of `pid` (Linux /proc)."""
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*/children"):
        found |= {int(c) for c in task.read_text().split()}
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="the kernel's parent-death signal is Linux's"
)
def test_a_killed_campaign_leaves_no_worker_running(tmp_path):
    """SIGKILL of `cellbot campaign --jobs 2` (no chance to clean up): its workers end with it instead of
    running their scenarios on for minutes."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "cellbot.cli", "campaign", "--scenarios", "2", "--quick", "--jobs", "2"]
        + ["--out", str(tmp_path / "c")],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while len(_children(proc.pid)) < 3 and time.monotonic() < deadline:  # 2 workers + resource tracker
            time.sleep(0.1)
        children = _children(proc.pid)
        assert len(children) >= 3, "the campaign started no workers"
        time.sleep(2.0)  # the workers run their initializer, then their scenarios
    finally:
        proc.kill()
        proc.wait()
    deadline = time.monotonic() + 60
    while any(_alive(c) for c in children) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [c for c in children if _alive(c)]
    for c in left:
        os.kill(c, signal.SIGKILL)
    assert not left, f"processes {left} of the killed campaign still ran"


def test_a_run_a_guard_stopped_counts_as_a_loss_however_low_its_error_so_far():
    """A runaway stopped early has little error yet: it must count against the controller, not for it."""
    from cellbot.workflow.campaign import summarize

    def entry(index, stopped):
        tabulated = {
            "mean_error_um": 0.5,
            "max_error_um": 1.0,
            **({"stopped": "runaway: ..."} if stopped else {}),
        }
        return {
            "index": index,
            "tracking": {"naive": {"mean_error_um": 1.0, "max_error_um": 2.0}, "gp_tabulated": tabulated},
            "improvement_vs_naive": {"gp_tabulated": {"mean_error_pct": -50.0, "max_error_pct": -50.0}},
        }

    c = summarize([entry(0, False), entry(1, True)], "gp_tabulated", CampaignSettings())
    stats = c["controllers"]["gp_tabulated"]
    assert stats["win_rate_vs_naive"] == 0.5 and stats["within_5pct_of_naive_rate"] == 0.5
    assert stats["stopped_runs"] == 1


def test_the_errors_at_the_true_positions_are_summarised_beside_the_measured_ones():
    """The simulator knows where the cellbot is; its errors there leave out the tracking noise that the
    measured ones hold, which no controller removes. Both are reported; measured ones stay the headline."""
    from cellbot.workflow.campaign import _markdown, summarize

    def entry(index, true_default):
        return {
            "index": index,
            "speed_um_s": 5.0,
            "tracking": {
                "naive": {"mean_error_um": 1.0, "max_error_um": 3.0},
                "gp_tabulated": {"mean_error_um": 0.5, "max_error_um": 2.4},
            },
            "tracking_true_position": {
                "naive": {"mean_error_um": 0.9, "max_error_um": 2.5},
                "gp_tabulated": true_default,
            },
            "improvement_vs_naive": {"gp_tabulated": {"mean_error_pct": -50.0, "max_error_pct": -20.0}},
        }

    runs = [
        entry(0, {"mean_error_um": 0.45, "max_error_um": 1.5}),
        entry(1, {"mean_error_um": 0.36, "max_error_um": 1.0}),
    ]
    c = summarize(runs, "gp_tabulated", CampaignSettings())
    truth = c["controllers"]["gp_tabulated"]["true_position"]
    assert truth["max_error_um"]["worst"] == 1.5
    assert truth["mean_error_pct_vs_naive"]["median"] == pytest.approx(-55.0)  # -50 % and -60 %
    assert truth["max_error_pct_vs_naive"]["median"] == pytest.approx(-50.0)  # -40 % and -60 %
    assert "mean_error_pct_vs_naive" not in c["controllers"]["naive"]["true_position"]
    assert c["controllers"]["gp_tabulated"]["max_error_pct_vs_naive"]["median"] == -20.0  # measured: as given
    assert "At the simulator's true positions" in _markdown(c, [])
    del runs[1]["tracking_true_position"]  # a campaign saved before: no true-position figures
    assert "true_position" not in summarize(runs, "gp_tabulated", CampaignSettings())["controllers"]["naive"]
