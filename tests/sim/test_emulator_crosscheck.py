"""Cross-check: the Python emulator and the real firmware (in simavr) given the same command sequence.

Both back ends are driven through the back-end interface only. Replies must be
identical (INFO may differ in the ISR_LOAD capability, which only real firmware
measures), STATUS must agree in state, fault and counters, and the coil duties
must agree where timing does not matter: static fields and off exactly (up to
the 8-bit PWM step), rolling fields up to the PWM step and the firmware's sine
table once the real firmware's command latency (UART time plus its processing,
a few ms, within the SPEC's 5 ms) is taken out.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from cellbot import protocol as p
from cellbot.sim.emulator import DEFAULT_CONFIG, FirmwareEmulator
from cellbot.sim.rig import BackendUnavailable, make_backend

GRID_S = 1e-4
PWM_STEP = 1 / 255
ROLLING_TOLERANCE = 0.015  # two PWM steps + the firmware's sine table resolution at amplitude 0.8
MAX_COMMAND_LATENCY_S = 5e-3  # SPEC section 8: replies within 5 ms; the field follows with its ACK


def _bad_crc(frame: bytes) -> bytes:
    corrupt = bytearray(frame)
    corrupt[2] ^= 0x01
    return bytes(corrupt)


def script() -> list[tuple[float, bytes]]:
    """(time, bytes) pairs: every message, refusals, a static field, a rolling field, a watchdog trip, STOP."""
    roll = p.SetRolling(frequency_hz=2.0, heading_rad=0.5, amplitude=0.8)
    steps = [
        (0.010, p.encode(p.Hello(), 1)),
        (0.020, p.encode(p.GetConfig(), 2)),
        (0.030, p.encode(p.SetRolling(frequency_hz=25.0, heading_rad=0.0, amplitude=0.5), 3)),  # > f_max
        (0.040, _bad_crc(p.encode(p.Heartbeat(), 4))),
        (0.050, b"\x00\x05\x01\x02\x03\x00"),  # bad COBS
        (0.060, p.encode(p.SetStatic(bx=0.25, by=-0.5, bz=1.0), 5)),
        (0.200, p.encode(replace(DEFAULT_CONFIG, chirality=-1), 6)),  # BAD_STATE while ACTIVE
        (0.300, p.encode(roll, 7)),
    ]
    steps += [(0.300 + 0.1 * k, p.encode(p.Heartbeat(), 7 + k)) for k in range(1, 11)]  # hold 1 s
    steps += [
        (2.000, p.encode(p.Stop(), 20)),  # after the watchdog tripped at 1.8 s
        (2.100, p.encode(replace(DEFAULT_CONFIG, coil_gain=(0.5,) * 6), 21)),
        (2.110, p.encode(p.SetStatic(bx=0.5, by=0.0, bz=-0.5), 22)),
        (2.200, p.encode(p.Stop(), 23)),
    ]
    return steps


@dataclass
class Run:
    replies: list[p.Message]
    statuses: list[p.Status]
    t_s: np.ndarray  # duty samples as the back end returned them, each held until the next
    duties: np.ndarray

    def held_at(self, times_s: np.ndarray) -> np.ndarray:
        return self.duties[np.maximum(np.searchsorted(self.t_s, times_s, side="right") - 1, 0)]


def drive(backend, steps, end_s: float = 2.5) -> Run:
    decoder, messages, times, duties = p.StreamDecoder(), [], [], []
    for t_s, data in [*steps, (end_s, b"")]:
        t, d = backend.advance_to(t_s)
        times.append(t)
        duties.append(d)
        backend.write(data)
    backend.advance_to(end_s + 0.05)  # let the last answers cross the UART
    for item in decoder.feed(backend.read()):
        assert isinstance(item, p.Packet), item
        messages.append(item.message)
    return Run(
        replies=[m for m in messages if not isinstance(m, p.Status)],
        statuses=[m for m in messages if isinstance(m, p.Status)],
        t_s=np.concatenate(times),
        duties=np.concatenate(duties),
    )


def rolling_error(a: Run, b: Run, start_s: float, stop_s: float) -> tuple[float, float]:
    """Smallest max |duty difference| over the window when b may lag a by up to the command latency; (error, lag)."""
    grid = np.arange(start_s, stop_s, GRID_S)
    target = b.held_at(grid)
    return min(
        (float(np.abs(a.held_at(grid - lag) - target).max()), lag)
        for lag in np.arange(0.0, MAX_COMMAND_LATENCY_S, 5e-5)
    )


def differences(a: Run, b: Run) -> list[str]:
    """Everything in which two runs disagree beyond what timing and quantisation allow."""
    found = []
    strip_isr = int(p.Capability.ISR_LOAD)
    norm = [
        replace(m, capabilities=m.capabilities & ~strip_isr) if isinstance(m, p.Info) else m
        for m in a.replies
    ]
    norm_b = [
        replace(m, capabilities=m.capabilities & ~strip_isr) if isinstance(m, p.Info) else m
        for m in b.replies
    ]
    if norm != norm_b:
        found.append(f"replies differ:\n  {norm}\n  {norm_b}")
    keys = (
        "state",
        "fault",
        "last_seq",
        "frames_ok",
        "crc_errors",
        "framing_errors",
        "rejected",
        "watchdog_trips",
    )
    last_a, last_b = a.statuses[-1], b.statuses[-1]
    if any(getattr(last_a, k) != getattr(last_b, k) for k in keys):
        found.append(f"final STATUS differs:\n  {last_a}\n  {last_b}")
    if abs(len(a.statuses) - len(b.statuses)) > 1:
        found.append(f"{len(a.statuses)} vs {len(b.statuses)} STATUS messages")
    windows = {  # each starts more than the command latency after its command
        "static": (0.07, 0.29, PWM_STEP + 1e-9),
        "off after the watchdog": (1.81, 2.1, 0.0),
        "static with gain 0.5": (2.12, 2.19, PWM_STEP + 1e-9),
        "off after STOP": (2.21, 2.5, 0.0),
    }
    for name, (start, stop, tolerance) in windows.items():
        grid = np.arange(start, stop, GRID_S)
        error = np.abs(a.held_at(grid) - b.held_at(grid)).max()
        if error > tolerance:
            found.append(f"{name}: duties differ by {error:.4f} > {tolerance:.4f}")
    error, lag = rolling_error(a, b, 0.32, 1.78)
    if error > ROLLING_TOLERANCE:
        found.append(
            f"rolling: duties differ by {error:.4f} > {ROLLING_TOLERANCE:.4f} (best lag {lag * 1e3:.2f} ms)"
        )
    return found


def test_the_cross_check_catches_a_driver_that_maps_the_field_differently():
    """The comparison itself can fail: a driver with its chirality flipped is caught."""
    reference = drive(FirmwareEmulator(), script())
    flipped = FirmwareEmulator()
    flipped.config = replace(DEFAULT_CONFIG, chirality=-1)
    found = differences(reference, drive(flipped, script()))
    assert any(f.startswith("rolling") for f in found) and not any(f.startswith("static:") for f in found)
    assert differences(reference, drive(FirmwareEmulator(), script())) == []


@pytest.mark.simavr
def test_python_emulator_and_real_firmware_agree_on_the_same_command_sequence():
    try:
        avr = make_backend("avr")
    except BackendUnavailable as exc:
        pytest.skip(f"real firmware back end not available: {exc}")
    try:
        found = differences(drive(FirmwareEmulator(), script()), drive(avr, script()))
    finally:
        avr.close()
    assert found == [], "\n".join(found)
