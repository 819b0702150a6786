"""The lockstep rig runs the live stack's node code over the in-process bus: what travels, and that it repeats."""

import math

import numpy as np

from cellbot.bus.messages import Detection, FieldRequest, FirmwareStatus, Frame, RobotState
from cellbot.control.command import FieldCommand
from cellbot.rig import load_rig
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
