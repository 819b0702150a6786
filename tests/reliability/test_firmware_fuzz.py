"""10,000 random, mutated and refused frames through the coil driver: the real firmware in simavr
and the Python emulator, in lockstep simulated time, paced like the link (one request, then its
answer). tests/firmware/test_simavr_fuzz.py checks the firmware's counters against the host codec;
this checks each frame: a resync after every one, and the NACK code of every refused frame.

After every fuzzed frame comes a HEARTBEAT probe that must be ACKed; every well-formed frame with
a bad version, id, length, a NaN or a value out of limits must get its NACK; the coils never leave
[-1, 1] and the applied command never exceeds the driver's limits; the firmware never crashes.
Seeded: the same bytes every run.
"""

import random

import numpy as np
import pytest

from cellbot import protocol as p
from cellbot.sim.rig import BackendUnavailable, make_backend

from .fuzz_frames import COMMANDS, DRIVER_F_MAX_HZ, fuzz_cases, random_message

N_FIRMWARE = 10_000
BATCH = 200  # a new random field command every this many cases
SEED = 77
LINE_S_PER_BYTE = 10 / 500_000  # 500000 baud, 8N1
# The host waits for each answer (SPEC section 8: within 5 ms), as the link does; a driver fed
# frames back to back at the full line rate cannot answer all of them (its replies are longer).
REPLY_S = 0.005


@pytest.fixture(params=["python", pytest.param("avr", marks=pytest.mark.simavr)])
def driver(request):
    try:
        backend = make_backend(request.param)
    except BackendUnavailable as exc:
        pytest.skip(str(exc))
    yield request.param, backend
    backend.close()


def handshake(backend, decoder):
    """HELLO until INFO, as the link does (the firmware ignores the line while it boots)."""
    for _ in range(50):
        backend.write(p.encode(p.Hello(), 0))
        backend.advance_to(backend.time_s + 0.02)
        if any(
            isinstance(item, p.Packet) and isinstance(item.message, p.Info)
            for item in decoder.feed(backend.read())
        ):
            return
    raise AssertionError("the driver never answered HELLO")


def test_fuzzed_frames_never_crash_the_driver_nor_drive_the_coils_out_of_limits(driver):
    name, backend = driver
    cases = fuzz_cases(SEED, N_FIRMWARE, COMMANDS)
    rng = random.Random(SEED)
    decoder = p.StreamDecoder()
    handshake(backend, decoder)
    duty_max, statuses, refusals_checked, missed = 0.0, [], 0, []
    for i, case in enumerate(cases):
        stream = p.encode(random_message(rng, COMMANDS), 0) if i % BATCH == 0 else b""  # a field on (or off)
        probe_seq = i % 60_000 + 1
        stream += case.data + p.encode(p.Heartbeat(), probe_seq)
        backend.write(stream)
        _, duties = backend.advance_to(backend.time_s + len(stream) * LINE_S_PER_BYTE + REPLY_S)
        duty_max = max(duty_max, float(np.abs(duties).max(initial=0.0)))
        replies = [item.message for item in decoder.feed(backend.read()) if isinstance(item, p.Packet)]
        if not any(isinstance(r, p.Ack) and r.ack_seq == probe_seq for r in replies):
            missed.append((i, case))
        if case.kind == "refused":
            assert any(
                isinstance(r, p.Nack) and (r.ack_seq, r.error) == (case.seq, case.error) for r in replies
            ), f"{name}: no NACK {case.error.name} for {case.data.hex()}"
            refusals_checked += 1
        statuses += [r for r in replies if isinstance(r, p.Status)]
    assert not missed, f"{name}: no resync after {len(missed)} fuzzed frames, first {missed[0]}"
    assert duty_max <= 1.0
    # a static field reports its magnitude |B| (up to sqrt 3 with every component at its limit)
    assert all(s.frequency_hz <= DRIVER_F_MAX_HZ and s.amplitude <= np.sqrt(3) + 1e-6 for s in statuses)
    final = statuses[-1]
    print(
        f"\n{name} driver fuzz: {N_FIRMWARE} cases in {backend.time_s:.1f} s simulated; frames_ok {final.frames_ok}, "
        f"crc_errors {final.crc_errors}, framing_errors {final.framing_errors}, rejected {final.rejected}; "
        f"{refusals_checked} refusals NACKed as expected; max |duty| {duty_max:.3f}"
    )
    assert refusals_checked > 0.15 * N_FIRMWARE and final.crc_errors + final.framing_errors > 0.5 * N_FIRMWARE
