"""When the link's serial side must run next without new input (LinkNode.next_due_s): on the simulated
clock the simulator steps on to that time, so it must name every time something falls due, and never a
time already past (the link would then run on every step)."""

import dataclasses

import pytest

from cellbot.control.command import FieldCommand
from cellbot.nodes.link import TICK_S
from cellbot.rig import load_rig
from cellbot.workflow.lockstep import LockstepRig

COMMAND = FieldCommand(1.0, 0.5, 1.0)


def lockstep_rig(**safety) -> LockstepRig:
    config = load_rig()
    config.safety = dataclasses.replace(config.safety, **safety)
    return LockstepRig(config)


def replies_in(rig: LockstepRig) -> None:
    """10 ms on, and the link reads what the driver answered."""
    rig.sim.step(0.010)
    rig.link.process_pending()


def test_an_idle_link_waits_for_its_next_heartbeat_not_a_tick():
    with lockstep_rig() as rig:
        rig.tick()
        replies_in(rig)
        link, now = rig.link, rig.link.clock()
        assert link.session.connected and not link.session.awaiting_reply
        assert now + TICK_S < link.next_due_s() <= now + rig.config.serial.heartbeat_ms / 1000


def test_a_command_waiting_for_its_reply_is_looked_after_a_tick_on():
    with lockstep_rig() as rig:
        rig.tick()
        rig.apply(COMMAND)
        assert rig.link.session.awaiting_reply
        assert rig.link.next_due_s() == pytest.approx(rig.link.clock() + TICK_S)


def test_a_held_command_is_looked_at_again_when_it_goes_stale():
    with lockstep_rig(command_stale_ms=60) as rig:  # stale before the next heartbeat is due
        rig.tick()
        rig.apply(COMMAND)
        sent_s = rig.link.clock()
        replies_in(rig)
        assert not rig.link.session.awaiting_reply
        assert rig.link.next_due_s() == pytest.approx(sent_s + 0.060 + TICK_S)


def test_a_command_gone_stale_asks_for_nothing_before_the_next_heartbeat():
    with lockstep_rig(command_stale_ms=60) as rig:
        rig.tick()
        rig.apply(COMMAND)
        rig.tick()  # a period without a new command: stale, the field off
        replies_in(rig)
        link, now = rig.link, rig.link.clock()
        assert link.gate.decide(now).field_off and not link.session.awaiting_reply
        assert now + TICK_S < link.next_due_s()
