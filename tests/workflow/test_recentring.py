"""Re-centring during circular training: a drifting cellbot is brought back between sweeps.

The fake rig moves the cellbot by v = G u + drift (G: rotation, unequal axis gains, like the
simulator's default scenario) plus seeded Brownian steps. The job is built as `cellbot collect`
and the controller node build theirs (jobs.build_experiment) and played by run_experiment.
"""

import dataclasses
import json
import math

import numpy as np
import pytest

from cellbot.control.command import FieldCommand
from cellbot.control.script import CommandScript
from cellbot.errors import DataError
from cellbot.rig import load_rig
from cellbot.workflow.experiment import ScriptPolicy
from cellbot.workflow.jobs import JobSpec, LocalExecutor, build_experiment
from cellbot.workflow.recentring import RecentringController, RecentringSettings
from cellbot.workflow.runlog import RunLog
from cellbot.workflow.session import Observation

ROTATION_RAD = 1.66
GAIN = np.array(
    [[math.cos(ROTATION_RAD), -math.sin(ROTATION_RAD)], [math.sin(ROTATION_RAD), math.cos(ROTATION_RAD)]]
) @ np.diag([5.7, 4.7])
FLOW_UM_S = (-6.0, 3.5)
SWEEP = 40  # steps per sweep: small runs, the same structure as the paper's 160


class DriftingRig:
    """A cellbot that rolls by G u and is carried by a constant flow; seen everywhere."""

    dt_s = 0.1

    def __init__(self, drift_um_s=(0.0, 0.0), seed=0, lag_periods=0):
        self.drift = np.asarray(drift_um_s, dtype=float)
        self.rng = np.random.default_rng(seed)
        self.position = np.zeros(2)
        self.t_s = 0.0
        self.pending = [np.zeros(2)] * (lag_periods + 1)

    @property
    def time_s(self):
        return self.t_s

    def observe(self):
        p = self.position.copy()
        return Observation(self.t_s, p, np.zeros(2), True, True, p, "ACTIVE")

    def apply(self, command: FieldCommand):
        self.pending = self.pending[1:] + [command.control]

    def tick(self):
        u = self.pending[0]
        self.position = self.position + (GAIN @ u + self.drift) * self.dt_s + self.rng.normal(0, 0.2, 2)
        self.t_s += self.dt_s
        return self.observe()

    def close(self):
        pass


class DroppingRig(DriftingRig):
    """The drifting cellbot through a camera that drops every frame of the periods `dropped` says."""

    def __init__(self, drift_um_s, dropped):
        super().__init__(drift_um_s)
        self.dropped, self.period = dropped, 0

    def observe(self):
        obs = super().observe()
        return dataclasses.replace(obs, found=False) if self.dropped(self.period) else obs

    def tick(self):
        self.period += 1
        return super().tick()


def run(tmp_path, rig_drift, session=None, **recentring):
    spec = JobSpec(
        "circular",
        str(tmp_path / "c.run.npz"),
        steps_per_sweep=SWEEP,
        recentring=RecentringSettings(**recentring),
    )
    return LocalExecutor(session or DriftingRig(rig_drift), load_rig()).run(spec), spec


def sweep_commands(log):
    sweeps = log.array("recentring") == 0
    return np.column_stack([log.array("frequency_hz")[sweeps], log.array("heading_rad")[sweeps]])


def test_a_constant_flow_is_undone_between_sweeps_and_every_sweep_completes(tmp_path):
    radius = 60.0
    log, _ = run(tmp_path, FLOW_UM_S, radius_um=radius)
    recentring = log.array("recentring") > 0
    script = CommandScript.circular(5.0, 1.0, 0.1, steps_per_sweep=SWEEP)
    assert recentring.sum() > 0 and len(log) == len(script.steps) + recentring.sum()
    # the sweeps played in full and in order: the same commands as the open-loop script
    expected = np.array([[s.frequency_hz, s.heading_rad] for s in script.steps])
    np.testing.assert_array_equal(sweep_commands(log), expected)
    # re-centring keeps the cellbot near the radius (the flow carries it ~1.3 um per period)
    distance = np.hypot(*log.array("position_um").T)
    assert distance.max() < radius + 15
    # without it, the flow takes it 280 um away
    open_loop, _ = run(tmp_path, FLOW_UM_S, enabled=False)
    assert np.hypot(*open_loop.array("position_um").T).max() > 250
    # re-centring only happens at sweep boundaries and ends close to the start
    starts = np.flatnonzero(np.diff(recentring.astype(int)) == 1) + 1
    ends = np.flatnonzero(np.diff(recentring.astype(int)) == -1) + 1
    sweep_index = np.cumsum(~recentring) - 1  # script period of each row
    assert all(sweep_index[s] % SWEEP == SWEEP - 1 for s in starts)
    assert np.all(distance[ends] <= 5.0)
    # every re-centring command respects f <= f_max
    assert log.array("frequency_hz")[recentring].max() <= 5.0 + 1e-9
    np.testing.assert_array_equal(log.array("reference_um")[recentring], np.zeros((recentring.sum(), 2)))


def test_without_drift_the_script_is_the_open_loop_one(tmp_path):
    log, spec = run(tmp_path, (0.0, 0.0))
    reference = CommandScript.circular(5.0, 1.0, 0.1, steps_per_sweep=SWEEP)
    assert len(log) == len(reference.steps) and not log.array("recentring").any()
    played = np.column_stack([log.array("frequency_hz"), log.array("heading_rad"), log.array("amplitude")])
    expected = np.array([[s.frequency_hz, s.heading_rad, s.amplitude] for s in reference.steps])
    np.testing.assert_array_equal(played, expected)
    assert build_experiment(spec, load_rig(), np.zeros(2)).periods == len(reference.steps)


def test_radius_zero_recentres_after_every_sweep_that_moved_it(tmp_path):
    log, _ = run(tmp_path, (0.0, -2.0), radius_um=0.0)
    recentring = log.array("recentring").astype(int)
    phases = int(np.sum(np.diff(recentring) == 1))
    assert phases == 5 * 3 - 1  # every break


def test_a_frame_dropped_at_a_break_decides_by_the_last_sighting_and_a_stale_one_does_not(tmp_path):
    """Skipping the decision at a break whose frame was dropped (one in ten at 10 % drops) let a flow carry
    a campaign's cellbot out of view in the sweep after: it was seen in 36 % of its periods."""
    log, _ = run(tmp_path, None, DroppingRig((0.0, -2.0), lambda k: k == SWEEP), radius_um=0.0)
    recentring = log.array("recentring")
    assert recentring[SWEEP] == 1  # the first break, on the dropped frame, re-centres
    assert int(np.sum(np.diff(recentring.astype(int)) == 1)) == 5 * 3 - 1  # and so does every other
    blind = DroppingRig((0.0, -2.0), lambda k: SWEEP - 15 <= k <= SWEEP)  # from 1.5 s before it
    log, _ = run(tmp_path, None, blind, radius_um=0.0)
    assert log.array("recentring")[SWEEP] == 0  # where it was 1.5 s ago is not where it is
    assert int(np.sum(np.diff(log.array("recentring").astype(int)) == 1)) == 5 * 3 - 2


def test_a_cellbot_about_to_leave_the_view_in_a_sweep_is_brought_back_at_once(tmp_path):
    """The breaks' prediction can miss (a linear calibration knows no step-out): past interrupt_radius_um
    the sweep pauses for a phase and resumes where it paused, every sweep still played in full."""
    log, _ = run(tmp_path, FLOW_UM_S, radius_um=1e6, interrupt_radius_um=40.0)  # no break re-centres
    recentring = log.array("recentring") > 0
    starts = np.flatnonzero(np.diff(recentring.astype(int)) == 1) + 1
    sweep_index = np.cumsum(~recentring) - 1
    assert len(starts) >= 2 and any(sweep_index[s] % SWEEP != SWEEP - 1 for s in starts)  # mid-sweep
    assert np.hypot(*log.array("position_um").T).max() < 40.0 + 5
    script = CommandScript.circular(5.0, 1.0, 0.1, steps_per_sweep=SWEEP)
    expected = np.array([[s.frequency_hz, s.heading_rad] for s in script.steps])
    np.testing.assert_array_equal(sweep_commands(log), expected)
    # a phase that gives up does not start again before the next break: the sweeps go on
    log, _ = run(tmp_path, (-40.0, 0.0), radius_um=1e6, interrupt_radius_um=10.0, max_s=2.0)
    recentring = log.array("recentring").astype(int)
    assert (recentring == 0).sum() == 5 * 3 * SWEEP
    assert int(np.sum(np.diff(recentring) == 1)) <= 5 * 3


def test_the_dataset_keeps_recentring_periods_unless_asked_to_leave_them_out(tmp_path):
    log, _ = run(tmp_path, FLOW_UM_S, radius_um=60.0)
    recentring = log.array("recentring") > 0
    phases = int(np.sum(np.diff(recentring.astype(int)) == 1))
    assert len(log.to_dataset()) == len(log) - 1
    sweeps = log.to_dataset(with_recentring=False)
    # every sweep period but the last and the one right after each phase (actuation lag)
    assert len(sweeps) == int((~recentring).sum()) - 1 - phases
    assert len(set(sweeps.segment)) == phases + 1
    # what is left is the sweep design: frequencies 1..5 Hz, each over the full turn
    assert sorted(set(np.round(sweeps.frequency_hz, 9))) == [1.0, 2.0, 3.0, 4.0, 5.0]
    assert np.all(np.bincount(np.round(sweeps.frequency_hz).astype(int))[1:] >= 3 * SWEEP - phases - 1)


def test_the_controller_drives_to_the_target_through_a_rotated_mirrored_gain():
    mirrored = GAIN @ np.diag([1.0, -1.0])
    headings = np.linspace(0, 2 * np.pi, 80, endpoint=False)
    u = np.concatenate([f * np.column_stack([np.cos(headings), np.sin(headings)]) for f in (1.0, 2.0)])
    drift = np.array([-6.0, 3.5])
    controller = RecentringController(np.array([10.0, -5.0]), gain_per_s=1.0, f_max_hz=5.0)
    controller.fit(u, u @ mirrored.T + drift)
    np.testing.assert_allclose(controller.gain_matrix_, mirrored, atol=1e-9)
    position = np.array([14.0, -2.0])
    velocity = mirrored @ controller.control(position) + drift
    np.testing.assert_allclose(velocity, controller.target_um - position, atol=1e-9)  # gain 1/s
    far = controller.control(np.array([400.0, 300.0]))
    assert np.hypot(*far) == pytest.approx(5.0)


def test_one_frequency_sweep_is_enough_to_calibrate_but_one_heading_is_not():
    headings = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    u = np.column_stack([np.cos(headings), np.sin(headings)])
    controller = RecentringController(np.zeros(2), 1.0, 5.0).fit(u, u @ GAIN.T + [1.0, 2.0])
    np.testing.assert_allclose(controller.drift_, [1.0, 2.0], atol=1e-9)
    with pytest.raises(DataError, match="no full heading sweep"):
        RecentringController(np.zeros(2), 1.0, 5.0).fit(np.tile([1.0, 0.0], (20, 1)), np.ones((20, 2)))
    with pytest.raises(DataError, match="cannot be inverted"):
        RecentringController(np.zeros(2), 1.0, 5.0).fit(u, np.zeros((40, 2)))


def test_a_phase_that_cannot_arrive_gives_up_and_the_sweeps_go_on(tmp_path):
    # far stronger flow than the rolling speed: no phase can bring it back
    log, _ = run(tmp_path, (-40.0, 0.0), radius_um=10.0, max_s=2.0)
    recentring = log.array("recentring") > 0
    assert (~recentring).sum() == 5 * 3 * SWEEP
    lengths = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], recentring.astype(int), [0]]))))[::2]
    assert lengths.max() <= 20


def test_recentring_settings_travel_in_the_job_spec_and_bad_ones_are_refused():
    spec = JobSpec("circular", "x.npz", recentring=RecentringSettings(radius_um=80.0, max_s=5.0))
    assert JobSpec.from_json(spec.to_json()) == spec
    old = json.loads(spec.to_json())
    del old["recentring"]
    assert JobSpec.from_json(json.dumps(old)).recentring == RecentringSettings()
    with pytest.raises(ValueError, match="radius_um = -1.0 is below 0.0"):
        RecentringSettings(radius_um=-1.0)


def test_a_run_log_without_the_recentring_column_loads_as_all_sweeps(tmp_path):
    from cellbot.learning.archive import read_archive, write_archive
    from cellbot.workflow import runlog

    log, _ = run(tmp_path, (0.0, 0.0))
    header, arrays = read_archive(tmp_path / "c.run.npz", runlog.FORMAT, runlog.VERSION, "")
    del arrays["recentring"]
    write_archive(tmp_path / "old.npz", runlog.FORMAT, runlog.VERSION, header, arrays)
    old = RunLog.load(tmp_path / "old.npz")
    assert len(old) == len(log) and not old.array("recentring").any()
    del arrays["heading_rad"]
    write_archive(tmp_path / "bad.npz", runlog.FORMAT, runlog.VERSION, header, arrays)
    with pytest.raises(DataError, match="bad.npz.*'heading_rad'"):
        RunLog.load(tmp_path / "bad.npz")


def test_a_script_without_breaks_plays_as_before():
    policy = ScriptPolicy(
        CommandScript([CommandScript.circular(1.0, 1.0, 0.1, steps_per_sweep=4).steps[0]]), 0.1
    )
    assert policy.break_periods == () and policy.periods == 1
