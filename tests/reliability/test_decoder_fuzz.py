"""100,000 random and mutated frames through the host's decoder: no crash, nothing out of limits,
a resync after every one. Deterministic (fixed seed); the figures are printed (run with -s)."""

import random
import time

from cellbot import protocol as p
from cellbot.link.session import DriverSession
from cellbot.sim.emulator import FirmwareEmulator

from .fuzz_frames import fuzz_cases

N_HOST = 100_000
SEED = 20240909


def test_the_host_decoder_survives_100k_fuzzed_frames_and_resyncs_after_each():
    cases = fuzz_cases(SEED, N_HOST)
    rng = random.Random(SEED + 1)
    decoder = p.StreamDecoder()
    counts = {"packets": 0, "errors": 0, "refused_as_expected": 0}
    started = time.perf_counter()
    for i, case in enumerate(cases):
        probe = p.encode(p.Heartbeat(), i & 0xFFFF)
        stream = (
            case.data + (b"\x00" if rng.random() < 0.5 else b"") + probe
        )  # garbage ended by the probe, or not
        cut = rng.randrange(len(stream) + 1)
        items = decoder.feed(stream[:cut]) + decoder.feed(stream[cut:])  # split anywhere: state carries over
        *before, last = items
        assert (
            isinstance(last, p.Packet) and last.seq == i & 0xFFFF and isinstance(last.message, p.Heartbeat)
        ), f"case {i} ({case.kind}): no resync, got {items!r}"
        for item in before:
            assert isinstance(item, (p.Packet, p.ProtocolError)), f"case {i}: {item!r}"
            if isinstance(item, p.Packet):
                p.validate(item.message)  # a decoded message is always inside its limits
                counts["packets"] += 1
            else:
                counts["errors"] += 1
        if case.kind == "refused":
            (item,) = before
            if case.driver_limit:  # the protocol allows it; only the driver's configured f_max refuses it
                assert isinstance(item, p.Packet) and item.message.frequency_hz > 20.0
            else:
                assert isinstance(item, p.ProtocolError) and item.error == case.error, f"case {i}: {item!r}"
                counts["refused_as_expected"] += 1
        try:
            p.decode_frame(case.data)
        except p.ProtocolError:
            pass
    elapsed_s = time.perf_counter() - started
    kinds = {k: sum(c.kind == k for c in cases) for k in ("mutated", "random", "refused")}
    print(
        f"\nhost decoder fuzz: {N_HOST} cases {kinds}, {elapsed_s:.1f} s ({1e6 * elapsed_s / N_HOST:.1f} us/case), "
        f"{counts}, resync after every case"
    )
    assert counts["refused_as_expected"] > 0.15 * N_HOST and counts["errors"] > 0.7 * N_HOST


def test_the_driver_session_takes_any_garbage_without_raising():
    """The link's session state machine on a connected line full of fuzz: bad frames counted, never raised."""
    driver = FirmwareEmulator()
    session = DriverSession()
    driver.write(session.open(0.0))
    driver.advance_to(0.001)
    session.receive(driver.read(), 0.001)
    assert session.connected
    for i, case in enumerate(fuzz_cases(SEED + 2, 10_000)):
        session.receive(case.data + b"\x00", 0.001 * i)
        session.poll(0.001 * i)
    assert session.counters.bad_frames > 5_000
