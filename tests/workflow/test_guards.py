"""The workflow's guards on the simulated rig, through the `cellbot` entry point: a runaway cellbot
stops the field (exit 3, the likely cause named), a healthy run is not stopped, and Ctrl-C during
circular training keeps a dataset that loads."""

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from cellbot.cli import main
from cellbot.learning import Dataset
from cellbot.learning.model import CellbotModel
from cellbot.rig import load_rig
from cellbot.sim.scenario import load_default
from cellbot.workflow.jobs import LocalExecutor
from cellbot.workflow.lockstep import LockstepRig
from cellbot.workflow.runlog import RunLog
from cellbot.workflow.steps import collect_circular, metrics_of

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def default_model(tmp_path_factory):
    """A linear model of the default scenario from one short circular training run."""
    folder = tmp_path_factory.mktemp("model")
    rig = load_rig()
    with LockstepRig(rig, load_default(), seed=3) as session:
        _, dataset = collect_circular(
            LocalExecutor(session, rig), folder / "d.npz", sweeps=1, steps_per_sweep=60
        )
    CellbotModel.fit(dataset, with_gp=False, f_max_hz=rig.control.f_max_hz).save(folder / "m.npz")
    return folder / "m.npz"


def test_a_model_of_the_other_handedness_is_stopped_as_a_runaway(default_model, tmp_path, capsys):
    out = tmp_path / "t.npz"
    code = main(
        [
            "track",
            "--scenario",
            "mirrored_coils",
            "--seed",
            "1",
            "--no-gp",
            str(default_model),
            "--out",
            str(out),
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3 and len(err) == 1 and "runaway" in err[0] and "handedness" in err[0], err
    log = RunLog.load(out)  # the run so far is kept
    distance = np.linalg.norm(log.array("position_um") - log.array("reference_um"), axis=1)
    assert log.metadata["stopped"].startswith("runaway") and log.array("amplitude")[-1] == 0.0
    assert distance.max() < 150, distance.max()  # without the guard: 467 um away, exit code 0
    assert len(log) < 150, len(log)  # stopped within 15 s, not at the end of its 42 s


def test_the_same_model_on_its_own_scenario_runs_to_the_end(default_model, tmp_path):
    out = tmp_path / "t.npz"
    assert (
        main(["track", "--seed", "1", "--no-gp", str(default_model), "--size", "30", "--out", str(out)]) == 0
    )
    assert "stopped" not in RunLog.load(out).metadata


def _interrupt_once_checkpointed(argv, checkpoint):
    """Run `cellbot argv`, Ctrl-C it once its run log has a checkpoint on disk; (exit code, stderr lines)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "cellbot.cli", *argv],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not checkpoint.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert checkpoint.exists(), "no checkpoint of the run log appeared"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    return proc.returncode, err.strip().splitlines()


def test_ctrl_c_during_circular_training_keeps_a_dataset_that_loads(tmp_path):
    out = tmp_path / "c.npz"
    code, lines = _interrupt_once_checkpointed(
        ["collect", "circular", "--out", str(out)], tmp_path / "c.run.npz"
    )
    assert code == 130 and len(lines) == 1 and "interrupted" in lines[0], lines
    assert str(out) in lines[0] and "cellbot learn fit" in lines[0]
    assert len(Dataset.load(out)) > 0 and len(RunLog.load(tmp_path / "c.run.npz")) > 0


def test_ctrl_c_during_tracking_keeps_a_run_log_with_metrics(default_model, tmp_path):
    out = tmp_path / "t.npz"
    code, lines = _interrupt_once_checkpointed(
        ["track", "--model", str(default_model), "--out", str(out)], out
    )
    assert code == 130 and len(lines) == 1 and str(out) in lines[0] and "cellbot report" in lines[0], lines
    assert metrics_of(RunLog.load(out)).samples >= 50  # at least the first checkpoint's periods
