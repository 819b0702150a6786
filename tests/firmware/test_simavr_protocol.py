"""The host codec talks to the real firmware under simavr: handshake, commands, telemetry, refusals."""

from __future__ import annotations

import struct
from dataclasses import replace

import pytest
from cobs import cobs

from cellbot import protocol as p
from tests.firmware.lockstep_host import LockstepHost

pytestmark = pytest.mark.simavr


def test_hello_gets_info_with_these_definitions(firmware):
    host = LockstepHost(firmware)
    host.advance(0.01)  # boot
    info = host.request(p.Hello())
    assert isinstance(info, p.Info)
    assert info.protocol_version == 1 and info.definitions_hash == p.DEFINITIONS_HASH
    assert (info.firmware_major, info.firmware_minor, info.firmware_patch) == (0, 1, 0)
    assert info.coil_count == 6 and info.synthesis_rate_hz >= 8000
    assert info.capabilities == (p.Capability.ROLLING | p.Capability.STATIC | p.Capability.CONFIG_PERSIST
                                 | p.Capability.ISR_LOAD | p.Capability.FIELD_SAMPLE | p.Capability.RESET)
    assert (info.f_max_hz, info.amplitude_max, info.watchdog_timeout_ms, info.telemetry_period_ms) == (20.0, 1.0, 500, 100)


def test_set_rolling_is_acked_and_reported_in_status(firmware):
    host = LockstepHost(firmware)
    host.advance(0.01)
    ack = host.request(p.SetRolling(frequency_hz=2.0, heading_rad=0.5, amplitude=0.8))
    assert ack == p.Ack(ack_seq=host.seq, ack_msg_id=p.SetRolling.DEF.id)
    host.advance(0.25)
    status = host.statuses()[-1]
    assert status.state == p.State.ACTIVE and status.fault == p.Fault.NONE
    assert status.frequency_hz == 2.0 and status.amplitude == pytest.approx(0.8)
    assert status.last_seq == host.seq and status.frames_ok == 1
    assert 0 < status.isr_load_permille < 1000
    uptimes = [s.uptime_ms for s in host.statuses()]
    assert uptimes == sorted(uptimes) and uptimes[-1] >= 200


@pytest.mark.parametrize(
    "frame, code",
    [
        (p.encode(p.SetRolling(frequency_hz=25.0, heading_rad=0.0, amplitude=0.5), 1), p.ErrorCode.OUT_OF_RANGE),
        (p.encode(p.SetRolling(frequency_hz=float("nan"), heading_rad=0.0, amplitude=0.5), 1, check=False),
         p.ErrorCode.NOT_FINITE),
        (p.encode(p.SetStatic(bx=0.0, by=0.0, bz=1.5), 1, check=False), p.ErrorCode.OUT_OF_RANGE),
        (p.encode(p.Ack(ack_seq=1, ack_msg_id=2), 1), p.ErrorCode.UNKNOWN_MESSAGE),
    ],
    ids=["above f_max", "nan", "beyond limits", "driver-to-host id"],
)
def test_bad_commands_are_nacked_and_change_nothing(firmware, frame, code):
    host = LockstepHost(firmware)
    host.advance(0.01)
    firmware.write(frame)
    host.advance(0.15)
    replies = [pk.message for pk in host.packets if not isinstance(pk.message, p.Status)]
    assert replies == [p.Nack(ack_seq=1, ack_msg_id=p.decode_frame(frame[1:-1], check=False).message.DEF.id,
                              error=code)]
    status = host.statuses()[-1]
    assert status.state == p.State.IDLE and status.rejected == 1 and status.frames_ok == 1
    t, d = host.duty_samples()
    assert not d.any()


def test_bad_version_and_length_are_nacked(firmware):
    host = LockstepHost(firmware)
    host.advance(0.01)
    for version, payload, code in [(2, b"", p.ErrorCode.BAD_VERSION), (1, b"\x01\x02", p.ErrorCode.BAD_LENGTH)]:
        body = struct.pack("<BBH", version, p.Heartbeat.DEF.id, 9) + payload
        firmware.write(b"\x00" + cobs.encode(body + struct.pack("<H", p.crc16(body))) + b"\x00")
        host.advance(0.01)
        assert host.packets[-1].message == p.Nack(ack_seq=9, ack_msg_id=p.Heartbeat.DEF.id, error=code)


def test_set_config_round_trips_and_is_refused_while_active(firmware):
    from cellbot.sim.emulator import DEFAULT_CONFIG
    from dataclasses import replace

    host = LockstepHost(firmware)
    host.advance(0.01)
    config = replace(DEFAULT_CONFIG, f_max_hz=5.0, chirality=-1, coil_gain=(0.5,) * 6)
    assert host.request(config) == p.Ack(ack_seq=host.seq, ack_msg_id=p.SetConfig.DEF.id)
    got = host.request(p.GetConfig())
    assert isinstance(got, p.Config) and got.f_max_hz == 5.0 and got.chirality == -1 and got.coil_gain == (0.5,) * 6
    assert isinstance(host.request(p.SetRolling(frequency_hz=6.0, heading_rad=0.0, amplitude=0.5)), p.Nack)
    host.request(p.SetRolling(frequency_hz=4.0, heading_rad=0.0, amplitude=0.5))
    assert host.request(DEFAULT_CONFIG).error == p.ErrorCode.BAD_STATE


def test_a_saved_config_survives_a_restart_of_the_board_through_the_eeprom_file(tmp_path):
    from cellbot.sim.avr_firmware import AvrFirmware

    eeprom = tmp_path / "board.eeprom"
    saved = replace(p.DEFAULT_CONFIG, telemetry_period_ms=40, watchdog_timeout_ms=1234, chirality=-1)
    with AvrFirmware(config_path=eeprom) as board:
        host = LockstepHost(board)
        host.advance(0.01)
        assert host.request(saved) == p.Ack(ack_seq=host.seq, ack_msg_id=p.SetConfig.DEF.id)
        assert host.request(p.SaveConfig(), wait_s=0.5) == p.Ack(ack_seq=host.seq, ack_msg_id=p.SaveConfig.DEF.id)
    assert eeprom.stat().st_size == 4096
    with AvrFirmware(config_path=eeprom) as board:
        host = LockstepHost(board)
        host.advance(0.01)
        config = host.request(p.GetConfig())
        assert (config.telemetry_period_ms, config.watchdog_timeout_ms, config.chirality) == (40, 1234, -1)
    with AvrFirmware(config_path=tmp_path / "fresh.eeprom") as board:  # no file yet: an erased EEPROM, defaults
        host = LockstepHost(board)
        host.advance(0.01)
        assert host.request(p.GetConfig()).telemetry_period_ms == p.DEFAULT_CONFIG.telemetry_period_ms


def test_fifty_back_to_back_heartbeats_get_fifty_acks(firmware):
    """SPEC 8: frames at the full line rate are each answered (or the drop counted; here none is)."""
    host = LockstepHost(firmware)
    host.advance(0.01)
    for _ in range(50):
        host.send(p.Heartbeat())  # all written at once: they enter the UART back to back at the line rate
    host.advance(0.15)
    acks = [pk.message for pk in host.packets if isinstance(pk.message, p.Ack)]
    assert [a.ack_seq for a in acks] == list(range(1, 51))
    assert host.statuses()[-1].replies_dropped == 0 and not host.errors


def test_reset_restarts_the_board_without_a_fault_and_loads_the_saved_config(firmware):
    host = LockstepHost(firmware)
    host.advance(0.01)
    saved = replace(p.DEFAULT_CONFIG, telemetry_period_ms=30)
    host.request(saved)
    assert isinstance(host.request(p.SaveConfig(), wait_s=0.5), p.Ack)
    host.request(p.DEFAULT_CONFIG)  # RAM differs from the EEPROM now
    host.request(p.SetRolling(frequency_hz=2.0, heading_rad=0.5, amplitude=0.8))
    assert host.request(p.Reset()) == p.Ack(ack_seq=host.seq, ack_msg_id=p.Reset.DEF.id)
    start = len(host.packets)
    host.advance(0.1)  # the ACK leaves, the 15 ms hardware watchdog restarts the MCU, it boots
    statuses = [pk for pk in host.packets[start:] if isinstance(pk.message, p.Status)]
    assert statuses and statuses[0].seq == 0  # a fresh boot: the driver's seq starts over
    first = statuses[0].message
    assert (first.state, first.fault, first.frames_ok) == (p.State.IDLE, p.Fault.NONE, 0) and first.uptime_ms == 30
    assert host.request(p.GetConfig()).telemetry_period_ms == 30
    _, duties = host.duty_samples()
    assert not duties[-1].any()
