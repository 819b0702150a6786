"""The lockstep rig runs the live stack's node code over the in-process bus: what travels, and that it repeats."""

import math
import signal

import numpy as np
import pytest

from cellbot.bus.messages import Detection, FieldRequest, FirmwareStatus, Frame, RobotState
from cellbot.control.command import FieldCommand
from cellbot.rig import load_rig
from cellbot.workflow.interrupts import HeldInterrupts
from cellbot.workflow.lockstep import LockstepRig

PERIODS = 30


def roll(rig: LockstepRig, periods: int):
    observations = []
    for k in range(periods):
        rig.apply(FieldCommand(3.0, math.remainder(0.2 * k, 2 * math.pi), 0.8))
        observations.append(rig.tick())
    return observations


def test_every_period_goes_frame_detection_state_request_through_the_bus():
    with LockstepRig(load_rig(), seed=2) as rig:
        topics = []
        for msg_type in (Frame, Detection, RobotState, FieldRequest, FirmwareStatus):
            rig.bus.subscribe(msg_type, callback=lambda m, name=msg_type.__name__: topics.append(name))
        observations = roll(rig, PERIODS)
        sent = rig.link.session.counters.sent
    per_frame = [t for t in topics if t in ("Frame", "Detection", "RobotState")]
    assert per_frame == ["Frame", "Detection", "RobotState"] * PERIODS  # one frame per 0.1 s period
    assert topics.count("FieldRequest") == PERIODS and "FirmwareStatus" in topics
    assert sent >= PERIODS  # each request left through the link's driver session
    assert all(o.found for o in observations[10:])
    assert np.hypot(*(observations[-1].position_um - observations[-1].true_position_um)) < 1.0


def test_the_same_seed_gives_the_same_run():
    def run():
        with LockstepRig(load_rig(), seed=2) as rig:
            return [(o.t_s, *o.position_um, *o.true_position_um, o.found) for o in roll(rig, PERIODS)]

    assert run() == run()


def test_ctrl_c_inside_a_period_lands_at_its_end_and_the_rig_closes_field_off():
    """A Ctrl-C in the middle of a simulator step must not leave the rig half stepped: the period
    completes, then KeyboardInterrupt; closing sends the link's STOP on a consistent state."""
    with LockstepRig(load_rig(), seed=2) as rig:
        roll(rig, 5)
        step, interrupted_at = rig.sim.step, []

        def ctrl_c_then_step(dt_s):
            if not interrupted_at:
                interrupted_at.append(rig.time_s)
                signal.raise_signal(signal.SIGINT)  # unheld, KeyboardInterrupt would come here
            step(dt_s)

        rig.sim.step = ctrl_c_then_step
        start_s = rig.time_s
        rig.apply(FieldCommand(3.0, 0.0, 0.8))
        with pytest.raises(KeyboardInterrupt):
            rig.tick()
        assert interrupted_at == [start_s]  # it came before the period's simulation step ...
        assert math.isclose(rig.time_s, start_s + rig.dt_s)  # ... and the period was finished first
        rig.sim.step = step
        rig.apply(FieldCommand.field_off())
        assert rig.tick().found  # the rig still runs
    assert rig.sim.backend.status_message().amplitude == 0.0  # the link's STOP arrived
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # given back on close


def test_a_second_ctrl_c_interrupts_at_once():
    held = HeldInterrupts().install()
    try:
        signal.raise_signal(signal.SIGINT)
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
        held.check()  # both were spent: nothing left to raise
    finally:
        held.restore()
