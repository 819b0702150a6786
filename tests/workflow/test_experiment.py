"""The experiment loop: the vision-lost rule, field off at the end whatever happens."""

import dataclasses

import numpy as np
import pytest

from cellbot.bus.messages import JobStatus
from cellbot.control.command import FieldCommand
from cellbot.control.script import CommandScript
from cellbot.workflow.experiment import Experiment, ScriptPolicy, run_experiment
from cellbot.workflow.runlog import RunLog
from cellbot.workflow.session import Observation


class FakeSession:
    """Counts periods; the cellbot is 'seen' except in the periods listed in `lost`."""

    dt_s = 0.1

    def __init__(self, lost=(), fail_at=None):
        self.k = 0
        self.lost = set(lost)
        self.fail_at = fail_at
        self.applied = []

    @property
    def time_s(self):
        return self.k * self.dt_s

    def observe(self):
        seen = self.k not in self.lost
        return Observation(self.time_s, np.zeros(2), np.zeros(2), seen, seen, np.zeros(2), "ACTIVE")

    def apply(self, command):
        self.applied.append(command)

    def tick(self):
        if self.k == self.fail_at:
            raise RuntimeError("camera unplugged")
        self.k += 1
        return self.observe()


def script(periods):
    return ScriptPolicy(CommandScript.circular(1.0, 1.0, 0.1, steps_per_sweep=periods, sweeps=1), 0.1)


def test_plays_every_period_and_ends_with_the_field_off(tmp_path):
    session = FakeSession()
    log = run_experiment(
        session, Experiment(script(20), RunLog(path=tmp_path / "r.npz"), vision_lost_frames=3)
    )
    assert len(log) == 20 and len(session.applied) == 21
    assert all(not c.is_field_off for c in session.applied[:20]) and session.applied[-1].is_field_off
    assert len(RunLog.load(tmp_path / "r.npz")) == 20


def test_field_off_once_the_cellbot_is_lost_for_n_periods_and_back_when_found():
    session = FakeSession(lost=range(5, 10))
    run_experiment(session, Experiment(script(20), RunLog(), vision_lost_frames=3))
    off = [c.is_field_off for c in session.applied[:20]]
    assert off[5:7] == [False, False] and off[7:10] == [True, True, True] and off[10] is False


def test_an_error_mid_run_still_turns_the_field_off_and_keeps_the_log(tmp_path):
    session = FakeSession(fail_at=7)
    with pytest.raises(RuntimeError, match="camera unplugged"):
        run_experiment(session, Experiment(script(20), RunLog(path=tmp_path / "r.npz"), vision_lost_frames=3))
    assert session.applied[-1] == FieldCommand.field_off()
    assert len(RunLog.load(tmp_path / "r.npz")) == 8


def test_a_job_waits_with_the_field_off_for_a_camera_that_dropped_its_first_frames():
    from cellbot.learning import DataError
    from cellbot.workflow.experiment import wait_until_seen

    session = FakeSession(lost=range(0, 3))
    assert wait_until_seen(session).found and session.k == 3
    assert len(session.applied) == 3 and all(c.is_field_off for c in session.applied)
    with pytest.raises(DataError, match="not seen for 2 s; bring it into view"):
        wait_until_seen(FakeSession(lost=range(0, 100)))


def test_a_job_reports_online_learning_as_jobstatus_carries_it():
    class Learner:  # what an OnlineLearner exposes after two checks
        counts = {"learned": 42}
        holdout_mae = [2.5, 1.9]

    def progress(learner):
        return Experiment(None, None, vision_lost_frames=5, learner=learner).learning_progress()

    assert progress(None) == {"online": False}
    assert progress(Learner()) == {"online": True, "learned": 42, "model_error_um_s": 1.9}
    Learner.holdout_mae = []
    assert np.isnan(progress(Learner())["model_error_um_s"])
    assert set(progress(Learner())) <= {f.name for f in dataclasses.fields(JobStatus)}
