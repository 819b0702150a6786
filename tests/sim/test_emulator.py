"""The Python firmware emulator against the coil-driver semantics (protocol/SPEC.md sections 4, 5, 7, 8).

Every test talks to the emulator through bytes, as the host does, and reads its
state from the STATUS it would send; synthesis is checked tick by tick against
an independent per-tick implementation of the SPEC's phase accumulator.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from cellbot import protocol as p
from cellbot.sim.emulator import DEFAULT_CONFIG, FirmwareEmulator

R = 10_000  # these tests pin the synthesis rate (the emulator's default is the firmware's 8 kHz)
VECTORS = Path(p.__file__).with_name("vectors") / "vectors.json"
ROLL = p.SetRolling(frequency_hz=2.0, heading_rad=0.5, amplitude=0.8)


class Host:
    """A minimal host: numbered frames to the driver, decoded messages back."""

    def __init__(self, driver: FirmwareEmulator):
        self.driver = driver
        self.seq = 0
        self.decoder = p.StreamDecoder()

    def send(self, msg: p.Message, seq: int | None = None) -> list[p.Message]:
        self.seq = self.seq + 1 if seq is None else seq
        self.driver.write(p.encode(msg, self.seq, check=False))
        return self.messages()

    def messages(self) -> list[p.Message]:
        items = self.decoder.feed(self.driver.read())
        assert all(isinstance(i, p.Packet) for i in items), items
        return [i.message for i in items]

    def advance(self, t_s: float):
        t, duties = self.driver.advance_to(t_s)
        return t, duties, self.messages()


def status(driver: FirmwareEmulator) -> p.Status:
    return driver.status_message()


def reference_duties(
    phase, increment, heading, amplitude, ticks, *, chirality=1, sign=(1, -1, 1, -1, 1, -1), gain=(1.0,) * 6
):
    """The SPEC's synthesis, one tick at a time in plain integers (the test oracle)."""
    out = []
    for _ in range(ticks):
        phase = (phase + increment) % 2**32
        phi = 2 * math.pi * phase / 2**32
        b = [
            amplitude * chirality * math.sin(phi) * math.cos(heading),
            amplitude * chirality * math.sin(phi) * math.sin(heading),
            amplitude * math.cos(phi),
        ]
        out.append([max(-1.0, min(1.0, sign[i] * gain[i] * b[i // 2])) for i in range(6)])
    return phase, np.array(out)


def f32(x: float) -> float:
    return float(np.float32(x))


# ---- boot, INFO, CONFIG -----------------------------------------------------------


def test_boots_idle_with_coils_off_and_answers_hello_with_info():
    driver = FirmwareEmulator(rate_hz=R, rig_id=7)
    host = Host(driver)
    s = status(driver)
    assert (s.state, s.fault, s.uptime_ms, s.frames_ok) == (p.State.IDLE, p.Fault.NONE, 0, 0)
    (info,) = host.send(p.Hello())
    assert info == p.Info(
        protocol_version=1,
        firmware_major=0,
        firmware_minor=1,
        firmware_patch=0,
        definitions_hash=p.DEFINITIONS_HASH,
        rig_id=7,
        capabilities=int(
            p.Capability.ROLLING
            | p.Capability.STATIC
            | p.Capability.CONFIG_PERSIST
            | p.Capability.FIELD_SAMPLE
            | p.Capability.RESET
        ),
        coil_count=6,
        f_max_hz=20.0,
        amplitude_max=1.0,
        watchdog_timeout_ms=500,
        telemetry_period_ms=100,
        synthesis_rate_hz=R,
    )
    t, duties, _ = host.advance(0.05)
    assert not duties.any()
    assert status(driver).state == p.State.IDLE  # HELLO changes nothing else


def test_get_config_answers_the_defaults_in_message_layout():
    host = Host(FirmwareEmulator(rate_hz=R))
    (config,) = host.send(p.GetConfig())
    assert config == p.Config(**vars(DEFAULT_CONFIG))
    assert DEFAULT_CONFIG.coil_sign == (1, -1, 1, -1, 1, -1) and DEFAULT_CONFIG.chirality == 1


def test_boot_after_hardware_reset_reports_fault_reset_until_a_field_command_or_stop():
    driver = FirmwareEmulator(rate_hz=R, boot_fault=p.Fault.RESET)
    host = Host(driver)
    assert (status(driver).state, status(driver).fault) == (p.State.IDLE, p.Fault.RESET)
    host.send(p.Hello())
    host.send(p.Heartbeat())
    assert status(driver).fault == p.Fault.RESET
    host.send(p.Stop())
    assert (status(driver).state, status(driver).fault) == (p.State.IDLE, p.Fault.NONE)
    driver = FirmwareEmulator(rate_hz=R, boot_fault=p.Fault.RESET)
    Host(driver).send(p.SetStatic(bx=0.1, by=0.0, bz=0.0))
    assert (status(driver).state, status(driver).fault) == (p.State.ACTIVE, p.Fault.NONE)


def test_constructor_refuses_bad_parameters_with_the_fix():
    with pytest.raises(ValueError, match="rate_hz is 500; the synthesis rate must be an integer >= 1000"):
        FirmwareEmulator(rate_hz=500)
    with pytest.raises(ValueError, match="integer"):
        FirmwareEmulator(rate_hz=8000.5)
    with pytest.raises(ValueError, match="boots with fault NONE or RESET"):
        FirmwareEmulator(rate_hz=R, boot_fault=p.Fault.WATCHDOG)


# ---- receiver checks ----------------------------------------------------------------


def _vectors():
    return json.loads(VECTORS.read_text())["vectors"] if VECTORS.exists() else []


@pytest.mark.skipif(not VECTORS.exists(), reason="protocol/vectors/vectors.json not generated yet")
@pytest.mark.parametrize("vector", _vectors(), ids=lambda v: v["name"])
def test_every_protocol_vector_gets_the_drivers_answer(vector):
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    frame = bytes.fromhex(vector["frame_hex"])
    driver.write(frame)
    replies = host.messages()
    expect = vector["expect"]
    s = status(driver)
    if expect["ok"]:
        mdef = p.message_class(expect["message"]).DEF
        (reply,) = replies
        if mdef.direction == "driver_to_host":
            assert reply == p.Nack(
                ack_seq=expect["seq"], ack_msg_id=mdef.id, error=p.ErrorCode.UNKNOWN_MESSAGE
            )
        elif mdef.name == "HELLO":
            assert isinstance(reply, p.Info)
        elif mdef.name == "GET_CONFIG":
            assert isinstance(reply, p.Config)
        elif mdef.name == "GET_FIELD_SAMPLE":
            assert isinstance(reply, p.FieldSample)
        else:
            assert reply == p.Ack(ack_seq=expect["seq"], ack_msg_id=mdef.id)
        assert s.frames_ok == (0 if mdef.name == "RESET" else 1)  # RESET restarts the counters after its ACK
    elif expect["nack"] is None:
        assert replies == []
        counter = {
            "CrcError": "crc_errors",
            "FramingError": "framing_errors",
            "FrameTooLong": "framing_errors",
        }
        assert getattr(s, counter[expect["error"]]) == 1
        assert s.frames_ok == 0 and s.rejected == 0
    else:
        with pytest.raises(p.ProtocolError) as refused:
            p.decode_frame(frame.strip(b"\x00"))
        (reply,) = replies
        assert reply == p.Nack(
            ack_seq=refused.value.seq, ack_msg_id=refused.value.msg_id, error=expect["nack"]
        )
        assert (s.frames_ok, s.rejected, s.state) == (1, 1, p.State.IDLE)


def test_framing_and_crc_errors_are_counted_and_never_answered():
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    good = p.encode(p.Heartbeat(), 1)
    corrupt = bytearray(good)
    corrupt[3] ^= 0x40
    driver.write(bytes(corrupt))  # CRC
    driver.write(b"\x00\x05\x01\x02\x03\x00")  # COBS code promises more bytes than the frame has
    driver.write(b"\x00\x02\x01\x01\x00")  # decodes to 2 bytes: shorter than header + CRC
    driver.write(b"\x00" + b"\x01" * 100 + b"\x00")  # no delimiter within 71 bytes
    driver.write(b"\x00\x00\x00")  # idle fill is not an error
    assert host.messages() == []
    s = status(driver)
    assert (s.crc_errors, s.framing_errors, s.frames_ok, s.rejected) == (1, 3, 0, 0)
    assert host.send(p.Heartbeat()) == [
        p.Ack(ack_seq=host.seq, ack_msg_id=p.Heartbeat.DEF.id)
    ]  # resynchronised


def test_a_frame_split_into_single_bytes_is_decoded_once():
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    for b in p.encode(p.Hello(), 9):
        driver.write(bytes([b]))
    assert [type(m) for m in host.messages()] == [p.Info]


@pytest.mark.parametrize(
    ("raw_body", "error"),
    [
        (bytes([2, 0x13, 5, 0]), p.ErrorCode.BAD_VERSION),
        (bytes([1, 0x7F, 5, 0]), p.ErrorCode.UNKNOWN_MESSAGE),
        (
            bytes([1, 0x85, 5, 0]),
            p.ErrorCode.UNKNOWN_MESSAGE,
        ),  # STATUS id, wrong length: still not for the driver
        (
            bytes([1, 0x83, 5, 0, 1, 0, 0x10]),
            p.ErrorCode.UNKNOWN_MESSAGE,
        ),  # a well-formed ACK sent to the driver
        (bytes([1, 0x13, 5, 0, 0]), p.ErrorCode.BAD_LENGTH),
    ],
)
def test_header_and_length_checks_nack_with_the_frames_seq_and_id(raw_body, error):
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    driver.write(b"\x00" + cobs.encode(raw_body + p.crc16(raw_body).to_bytes(2, "little")) + b"\x00")
    assert host.messages() == [p.Nack(ack_seq=5, ack_msg_id=raw_body[1], error=error)]
    s = status(driver)
    assert (s.frames_ok, s.rejected, s.last_seq) == (1, 1, 0)


@pytest.mark.parametrize(
    ("msg", "error"),
    [
        (p.SetRolling(frequency_hz=math.nan, heading_rad=0.0, amplitude=0.5), p.ErrorCode.NOT_FINITE),
        (p.SetRolling(frequency_hz=1.0, heading_rad=math.inf, amplitude=0.5), p.ErrorCode.NOT_FINITE),
        (p.SetRolling(frequency_hz=1.0, heading_rad=7.0, amplitude=0.5), p.ErrorCode.OUT_OF_RANGE),
        (p.SetRolling(frequency_hz=-1.0, heading_rad=0.0, amplitude=0.5), p.ErrorCode.OUT_OF_RANGE),
        (
            p.SetRolling(frequency_hz=25.0, heading_rad=0.0, amplitude=0.5),
            p.ErrorCode.OUT_OF_RANGE,
        ),  # > f_max 20
        (p.SetStatic(bx=0.0, by=-1.5, bz=0.0), p.ErrorCode.OUT_OF_RANGE),
        (p.SetStatic(bx=0.0, by=0.0, bz=-math.nan), p.ErrorCode.NOT_FINITE),
        # SET_CONFIG while ACTIVE: the state (check 6) before any value (checks 7-9)
        (p.SetConfig(**{**vars(DEFAULT_CONFIG), "chirality": 0}), p.ErrorCode.BAD_STATE),
        (p.SetConfig(**{**vars(DEFAULT_CONFIG), "coil_sign": (1, -1, 2, -1, 1, -1)}), p.ErrorCode.BAD_STATE),
        (p.SetConfig(**{**vars(DEFAULT_CONFIG), "watchdog_timeout_ms": 10}), p.ErrorCode.BAD_STATE),
        (
            p.SetConfig(**{**vars(DEFAULT_CONFIG), "coil_gain": (1.0, 1.0, 1.2, 1.0, 1.0, 1.0)}),
            p.ErrorCode.BAD_STATE,
        ),
    ],
)
def test_refused_commands_are_nacked_counted_and_change_nothing(msg, error):
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    host.send(ROLL, seq=40)
    host.advance(0.2)
    before = status(driver)
    assert host.send(msg, seq=41) == [p.Nack(ack_seq=41, ack_msg_id=msg.DEF.id, error=error)]
    after = status(driver)
    assert after.rejected == before.rejected + 1
    assert (after.state, after.last_seq, after.frequency_hz, after.amplitude) == (
        p.State.ACTIVE,
        40,
        2.0,
        f32(0.8),
    )
    _, duties, msgs = host.advance(0.7)  # a refused frame does not feed the watchdog: it trips at 0.5 s
    assert status(driver).fault == p.Fault.WATCHDOG
    assert host.send(p.GetConfig()) == [p.Config(**vars(DEFAULT_CONFIG))]


def test_limits_in_force_follow_the_configuration():
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    host.send(p.SetConfig(**{**vars(DEFAULT_CONFIG), "f_max_hz": 5.0, "amplitude_max": 0.5}))
    roll = host.send(p.SetRolling(frequency_hz=5.5, heading_rad=0.0, amplitude=0.5), seq=60)
    amp = host.send(p.SetRolling(frequency_hz=5.0, heading_rad=0.0, amplitude=0.6), seq=61)
    static = host.send(p.SetStatic(bx=0.0, by=0.0, bz=0.51), seq=62)
    assert [r[0].error for r in (roll, amp, static)] == [p.ErrorCode.OUT_OF_RANGE] * 3
    assert host.send(p.SetRolling(frequency_hz=5.0, heading_rad=0.0, amplitude=0.5), seq=63)[0] == p.Ack(
        ack_seq=63, ack_msg_id=p.SetRolling.DEF.id
    )
    assert host.send(p.SetStatic(bx=-0.5, by=0.5, bz=0.5))[0].DEF.name == "ACK"
    (info,) = host.send(p.Hello())
    assert (info.f_max_hz, info.amplitude_max) == (5.0, 0.5)


# ---- synthesis ------------------------------------------------------------------------


def test_rolling_field_is_the_spec_accumulator_tick_by_tick_and_phase_continuous_across_commands():
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    host.send(p.SetRolling(frequency_hz=20.0, heading_rad=0.5, amplitude=0.8))
    t1, d1, _ = host.advance(0.1)
    host.send(p.SetRolling(frequency_hz=13.7, heading_rad=-2.0, amplitude=0.3))
    t2, d2, _ = host.advance(0.2)
    inc1, inc2 = round(20.0 * 2**32 / R), round(f32(13.7) * 2**32 / R)
    phase, want1 = reference_duties(
        0, inc1, f32(0.5), f32(0.8), 1000
    )  # 1000 ticks: wraps the accumulator 4 times
    _, want2 = reference_duties(phase, inc2, -2.0, f32(0.3), 1000)
    np.testing.assert_array_equal(t1, np.arange(0, 1001) / R)
    np.testing.assert_allclose(d1[1:], want1, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(d1[0], np.zeros(6))  # sample 0: the state at the interval start
    np.testing.assert_allclose(d2[0], want1[-1], atol=0)  # held until the next tick
    np.testing.assert_allclose(d2[1:], want2, rtol=0, atol=1e-12)


def test_chirality_gain_and_sign_map_the_field_to_coils():
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    gain, sign = (0.5, 1.0, 0.25, 0.75, 1.0, 0.5), (1, -1, -1, 0, 1, 1)
    assert (
        host.send(
            p.SetConfig(**{**vars(DEFAULT_CONFIG), "coil_gain": gain, "coil_sign": sign, "chirality": -1})
        )[0].DEF.name
        == "ACK"
    )
    host.send(p.SetRolling(frequency_hz=3.0, heading_rad=1.0, amplitude=0.9))
    _, duties, _ = host.advance(0.05)
    _, want = reference_duties(
        0,
        round(3.0 * 2**32 / R),
        1.0,
        f32(0.9),
        500,
        chirality=-1,
        sign=sign,
        gain=tuple(f32(g) for g in gain),
    )
    np.testing.assert_allclose(duties[1:], want, rtol=0, atol=1e-12)
    assert not duties[:, 3].any()  # coil_sign 0 disables the coil


def test_static_field_is_constant_duties_from_the_next_tick():
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    host.advance(0.01)
    host.send(p.SetStatic(bx=0.25, by=-0.5, bz=1.0))
    t, duties, _ = host.advance(0.02)
    assert t.tolist() == [0.01, 0.0101]  # no sample while nothing changes
    np.testing.assert_array_equal(duties[1], [0.25, -0.25, -0.5, 0.5, 1.0, -1.0])
    t, duties, _ = host.advance(0.03)
    assert len(t) == 1 and t[0] == 0.02  # held


def test_stop_turns_every_coil_off_at_once_and_the_phase_survives():
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    host.send(p.SetRolling(frequency_hz=10.0, heading_rad=0.0, amplitude=1.0))
    host.advance(0.0123)
    (ack,) = host.send(p.Stop())
    assert ack.DEF.name == "ACK" and status(driver).state == p.State.IDLE
    t, duties, _ = host.advance(0.2)
    assert t[0] == 0.0123 and not duties.any()  # off already at the stop time, before any tick
    host.send(p.SetRolling(frequency_hz=10.0, heading_rad=0.0, amplitude=1.0))
    _, duties, _ = host.advance(0.2001)
    _, want = reference_duties(
        0, round(10.0 * 2**32 / R), 0.0, 1.0, 123 + 1
    )  # continues after the 123 ticks before
    np.testing.assert_allclose(duties[-1], want[-1], atol=1e-12)


def test_duties_stay_within_minus_one_and_one_and_the_interface_samples_are_ordered():
    driver = FirmwareEmulator(rate_hz=8000)
    host = Host(driver)
    host.send(p.SetRolling(frequency_hz=20.0, heading_rad=2.0, amplitude=1.0))
    t, duties, _ = host.advance(0.33333)
    assert np.all(np.diff(t) > 0) and t[0] == 0.0 and t[-1] <= 0.33333
    assert len(t) == 1 + math.floor(0.33333 * 8000)
    assert np.abs(duties).max() <= 1.0
    assert driver.time_s == 0.33333


def test_advance_to_the_past_is_refused():
    driver = FirmwareEmulator(rate_hz=R)
    driver.advance_to(1.0)
    with pytest.raises(ValueError, match=r"advance_to\(0.5\) is before the driver's time 1.0"):
        driver.advance_to(0.5)
    t, duties = driver.advance_to(1.0)  # zero-length interval: just the held state
    assert t.tolist() == [1.0] and duties.shape == (1, 6)


# ---- watchdog -------------------------------------------------------------------------------


def test_watchdog_trips_exactly_timeout_after_the_last_accepted_message():
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    host.send(ROLL)
    host.advance(0.3)
    host.send(p.Heartbeat())  # feeds the watchdog: next deadline 0.8 s
    host.advance(0.5)
    host.send(p.Hello())  # an answered message feeds it too: 1.0 s
    host.advance(0.9999)
    assert status(driver).state == p.State.ACTIVE
    t, duties, msgs = host.advance(1.2)
    s = status(driver)
    assert (s.state, s.fault, s.watchdog_trips) == (p.State.FAULT, p.Fault.WATCHDOG, 1)
    assert duties[t < 1.0].any() and not duties[t >= 1.0].any()
    assert t[-1] == 1.0  # coils off at the trip tick, then nothing changes
    assert (s.frequency_hz, s.heading_rad, s.amplitude) == (0.0, 0.0, 0.0)


def test_fault_is_left_by_a_field_command_or_stop_and_the_watchdog_sleeps_outside_active():
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    host.send(ROLL)
    host.advance(1.0)
    assert status(driver).fault == p.Fault.WATCHDOG
    host.send(ROLL)
    assert (status(driver).state, status(driver).fault) == (p.State.ACTIVE, p.Fault.NONE)
    host.advance(2.0)
    host.send(p.Stop())
    host.advance(10.0)  # IDLE: no watchdog
    s = status(driver)
    assert (s.state, s.fault, s.watchdog_trips) == (p.State.IDLE, p.Fault.NONE, 2)


def test_a_configured_watchdog_timeout_takes_effect_at_once():
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    host.send(p.SetConfig(**{**vars(DEFAULT_CONFIG), "watchdog_timeout_ms": 50}))
    host.send(p.SetStatic(bx=0.0, by=0.0, bz=0.5))
    host.advance(0.0499)
    assert status(driver).state == p.State.ACTIVE
    host.advance(0.05)
    assert status(driver).fault == p.Fault.WATCHDOG


# ---- configuration ---------------------------------------------------------------------------


def test_set_config_only_outside_active_and_takes_effect_at_once():
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    new = p.SetConfig(**{**vars(DEFAULT_CONFIG), "telemetry_period_ms": 250, "chirality": -1})
    host.send(ROLL)
    assert host.send(new, seq=90) == [
        p.Nack(ack_seq=90, ack_msg_id=p.SetConfig.DEF.id, error=p.ErrorCode.BAD_STATE)
    ]
    host.advance(1.0)  # watchdog trip: FAULT allows SET_CONFIG
    chirality_0 = p.SetConfig(**{**vars(new), "chirality": 0})
    assert host.send(chirality_0)[0].error == p.ErrorCode.OUT_OF_RANGE
    assert host.send(new, seq=91) == [p.Ack(ack_seq=91, ack_msg_id=p.SetConfig.DEF.id)]
    assert host.send(p.GetConfig()) == [p.Config(**vars(new))]
    _, _, msgs = host.advance(2.0)  # the new period restarts at the ACK (1.0 s): SPEC 5, "at once"
    assert [m.uptime_ms for m in msgs if isinstance(m, p.Status)] == [1250, 1500, 1750, 2000]


def test_state_is_checked_after_the_length_and_before_the_values():
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    host.send(ROLL)
    bad_values = p.SetConfig(**{**vars(DEFAULT_CONFIG), "f_max_hz": math.nan, "chirality": 0})
    assert host.send(bad_values, seq=50) == [
        p.Nack(ack_seq=50, ack_msg_id=p.SetConfig.DEF.id, error=p.ErrorCode.BAD_STATE)
    ]
    assert host.send(p.SaveConfig(), seq=51) == [
        p.Nack(ack_seq=51, ack_msg_id=p.SaveConfig.DEF.id, error=p.ErrorCode.BAD_STATE)
    ]
    body = bytes(
        [1, p.SetConfig.DEF.id, 52, 0, 7]
    )  # SET_CONFIG with a 1-byte payload: BAD_LENGTH comes first
    driver.write(b"\x00" + cobs.encode(body + p.crc16(body).to_bytes(2, "little")) + b"\x00")
    assert host.messages() == [
        p.Nack(ack_seq=52, ack_msg_id=p.SetConfig.DEF.id, error=p.ErrorCode.BAD_LENGTH)
    ]
    assert status(driver).state == p.State.ACTIVE


@pytest.mark.parametrize("vector", json.loads(VECTORS.read_text())["synthesis"], ids=lambda v: v["name"])
def test_field_samples_match_the_synthesis_vectors(vector):
    driver = FirmwareEmulator(rate_hz=vector["synthesis_rate_hz"])
    host = Host(driver)
    config = p.SetConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in vector["config"].items()})
    command = p.SetRolling(**{k: v for k, v in vector["command"].items() if k != "message"})
    host.send(config)
    host.send(command)
    for tick in range(
        800, vector["ticks"], 800
    ):  # heartbeats keep the watchdog fed; the accumulator ignores them
        host.advance(tick / driver.rate_hz)
        host.send(p.Heartbeat())
    host.advance(vector["ticks"] / driver.rate_hz)
    sample = [m for m in host.send(p.GetFieldSample()) if isinstance(m, p.FieldSample)][0]
    assert (sample.tick, sample.phase) == (vector["ticks"], vector["expect"]["phase"])
    assert np.allclose(sample.duty, vector["expect"]["duty"], atol=1e-6)  # the emulator computes in float64
    assert sample.driven_coils == sum(1 << i for i, s in enumerate(config.coil_sign) if s != 0)


def test_field_sample_reports_the_watchdog_trip_tick():
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    host.send(ROLL)
    host.advance(0.01)
    (fed,) = host.send(p.GetFieldSample())
    host.advance(0.6)
    (after,) = [m for m in host.send(p.GetFieldSample()) if isinstance(m, p.FieldSample)]
    assert after.watchdog_trip_tick - fed.tick == 500 * R // 1000
    assert after.driven_coils == 0 and not any(after.duty)


def test_save_config_persists_to_the_file_the_next_boot_reads(tmp_path):
    path = tmp_path / "eeprom.json"
    host = Host(FirmwareEmulator(rate_hz=R, config_path=path))
    new = p.SetConfig(**{**vars(DEFAULT_CONFIG), "coil_gain": (0.5,) * 6, "f_max_hz": 12.5})
    host.send(new)
    assert not path.exists()  # SET_CONFIG is RAM only
    assert host.send(p.SaveConfig(), seq=70) == [p.Ack(ack_seq=70, ack_msg_id=p.SaveConfig.DEF.id)]
    saved = json.loads(path.read_text())
    assert (saved["format"], saved["version"], saved["f_max_hz"]) == ("cellbot-driver-config", 1, 12.5)
    rebooted = Host(FirmwareEmulator(rate_hz=R, config_path=path))
    assert rebooted.send(p.GetConfig()) == [p.Config(**vars(new))]


def test_save_config_that_cannot_write_is_nacked_storage_failed(tmp_path):
    host = Host(FirmwareEmulator(rate_hz=R, config_path=tmp_path / "missing-folder" / "eeprom.json"))
    assert host.send(p.SaveConfig(), seq=3) == [
        p.Nack(ack_seq=3, ack_msg_id=p.SaveConfig.DEF.id, error=p.ErrorCode.STORAGE_FAILED)
    ]


@pytest.mark.parametrize(
    ("content", "why"),
    [
        ("{not json", "Expecting property name"),
        ('{"format": "cellbot-driver-config", "version": 2}', "version 1, found"),
        ('{"format": "cellbot-driver-config", "version": 1, "chirality": 1}', "missing field"),
        (
            json.dumps(
                {"format": "cellbot-driver-config", "version": 1, **vars(DEFAULT_CONFIG), "chirality": 0}
            ),
            "chirality = 0",
        ),
        (
            json.dumps(
                {"format": "cellbot-driver-config", "version": 1, **vars(DEFAULT_CONFIG), "coil_sign": [1, 1]}
            ),
            "coil_sign must be a list of 6",
        ),
    ],
)
def test_a_corrupt_config_file_boots_with_defaults_and_says_which_file_and_why(tmp_path, content, why):
    path = tmp_path / "eeprom.json"
    path.write_text(content)
    with pytest.warns(UserWarning, match=why) as warned:
        host = Host(FirmwareEmulator(rate_hz=R, config_path=path))
    assert str(path) in str(warned[0].message) and "default configuration" in str(warned[0].message)
    assert host.send(p.GetConfig()) == [p.Config(**vars(DEFAULT_CONFIG))]


# ---- telemetry and sequence numbers ---------------------------------------------------------------


def test_status_every_period_in_every_state_with_uptime_counters_and_applied_command():
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    _, _, idle = host.advance(0.35)
    host.send(ROLL, seq=300)
    _, _, active = host.advance(0.6)
    statuses = [m for m in idle + active if isinstance(m, p.Status)]
    assert [s.uptime_ms for s in statuses] == [100, 200, 300, 400, 500, 600]
    assert [s.state for s in statuses] == [0, 0, 0, 1, 1, 1]
    last = statuses[-1]
    assert (last.last_seq, last.frequency_hz, last.heading_rad, last.amplitude) == (
        300,
        2.0,
        f32(0.5),
        f32(0.8),
    )
    assert (last.frames_ok, last.isr_load_permille) == (1, 0)  # the emulator cannot measure ISR load
    assert statuses[0].frequency_hz == 0.0


def test_status_of_a_static_field_reports_its_direction_and_magnitude():
    driver = FirmwareEmulator(rate_hz=R)
    Host(driver).send(p.SetStatic(bx=0.3, by=-0.4, bz=0.0))
    s = status(driver)
    assert s.frequency_hz == 0.0
    assert s.heading_rad == pytest.approx(math.atan2(-0.4, 0.3), abs=1e-6)
    assert s.amplitude == pytest.approx(0.5, abs=1e-6)


def test_replies_are_ready_at_once_and_the_drivers_seq_counts_every_frame_sent():
    driver = FirmwareEmulator(rate_hz=R)
    decoder = p.StreamDecoder()
    seqs = []
    driver.write(p.encode(p.Hello(), 1))
    seqs += [pk.seq for pk in decoder.feed(driver.read())]  # no time passed: the answer is already there
    driver.advance_to(0.25)  # two STATUS
    driver.write(p.encode(p.SetRolling(frequency_hz=50.0, heading_rad=0.0, amplitude=0.5), 2))  # NACK
    seqs += [pk.seq for pk in decoder.feed(driver.read())]
    assert seqs == [0, 1, 2, 3]


def test_the_drivers_seq_wraps_at_65536():
    driver = FirmwareEmulator(rate_hz=1000)
    host = Host(driver)
    host.send(p.SetConfig(**{**vars(DEFAULT_CONFIG), "telemetry_period_ms": 10}))  # seq 0
    driver.advance_to(
        655.365
    )  # 65536 STATUS (every 10 ms from the new period at 0 s): seq 1 .. 65535, then 0
    frames = [f for f in driver.read().split(b"\x00") if f]  # COBS frames hold no zero byte
    assert len(frames) == 65536
    packets = [p.decode_frame(f) for f in frames[-3:]]
    assert [pk.seq for pk in packets] == [65534, 65535, 0]
    assert packets[-1].message.uptime_ms == 655_360


# ---- properties ----------------------------------------------------------------------------------

_frames = st.one_of(
    st.builds(lambda s: p.encode(p.Hello(), s), st.integers(0, 65535)),
    st.builds(lambda s: p.encode(p.Heartbeat(), s), st.integers(0, 65535)),
    st.builds(
        lambda f, h, a, s: p.encode(p.SetRolling(frequency_hz=f, heading_rad=h, amplitude=a), s, check=False),
        st.floats(-10, 120, width=32),
        st.floats(-7, 7, width=32),
        st.floats(0, 1.25, width=32),
        st.integers(0, 65535),
    ),
    st.binary(max_size=40),
)


@settings(max_examples=150, derandomize=True, deadline=None)
@given(st.lists(_frames, max_size=12), st.integers(1, 7))
def test_any_byte_stream_gets_exactly_one_answer_per_frame_that_passed_the_crc(chunks, split):
    driver = FirmwareEmulator(rate_hz=R)
    data = b"".join(chunks)
    for i in range(0, len(data), split):
        driver.write(data[i : i + split])
    answers = [pk.message for pk in p.StreamDecoder().feed(driver.read())]
    s = status(driver)
    assert all(isinstance(m, (p.Info, p.Ack, p.Nack)) for m in answers)
    assert len(answers) == s.frames_ok
    assert sum(isinstance(m, p.Nack) for m in answers) == s.rejected


_commands = st.one_of(
    st.just(p.Stop()),
    st.just(p.Heartbeat()),
    st.builds(
        p.SetRolling,
        frequency_hz=st.floats(0, 20, width=32),
        heading_rad=st.floats(-6.5, 6.5, width=32),
        amplitude=st.floats(0, 1, width=32),
    ),
    st.builds(
        p.SetStatic,
        bx=st.floats(-1, 1, width=32),
        by=st.floats(-1, 1, width=32),
        bz=st.floats(-1, 1, width=32),
    ),
)


@settings(max_examples=60, derandomize=True, deadline=None)
@given(st.lists(st.tuples(_commands, st.floats(0, 0.4)), min_size=1, max_size=10))
def test_coils_are_bounded_and_off_whenever_the_driver_is_not_active(steps):
    driver = FirmwareEmulator(rate_hz=R)
    host = Host(driver)
    for command, dt in steps:
        host.send(command)
        t_start = driver.time_s
        t, duties, _ = host.advance(t_start + dt)
        assert np.abs(duties).max() <= 1.0
        if status(driver).state != p.State.ACTIVE:
            trip_or_stop = t_start if isinstance(command, p.Stop) else t[-1]
            assert not duties[t >= trip_or_stop].any()


def test_reset_acks_then_restarts_with_the_saved_configuration(tmp_path):
    driver = FirmwareEmulator(rate_hz=R, config_path=tmp_path / "driver.json")
    host = Host(driver)
    saved = p.SetConfig(**{**vars(DEFAULT_CONFIG), "telemetry_period_ms": 40})
    host.send(saved)
    host.send(p.SaveConfig())
    host.send(p.SetConfig(**{**vars(DEFAULT_CONFIG), "telemetry_period_ms": 70}))  # in RAM only
    host.send(ROLL)
    host.advance(0.5)
    assert host.send(p.Reset(), seq=60) == [p.Ack(ack_seq=60, ack_msg_id=p.Reset.DEF.id)]
    after = status(driver)
    assert (after.state, after.fault, after.uptime_ms, after.frames_ok, after.last_seq) == (
        p.State.IDLE,
        p.Fault.NONE,
        0,
        0,
        0,
    )
    assert host.send(p.GetConfig()) == [p.Config(**vars(saved))]
    _, duties, msgs = host.advance(0.6)
    assert not duties.any()
    assert [m.uptime_ms for m in msgs if isinstance(m, p.Status)][:2] == [40, 80]
    (sample,) = host.send(p.GetFieldSample())
    assert sample.phase == 0 and sample.tick == round(0.1 * R)
