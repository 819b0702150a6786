"""The simavr harness: real-time mode on a pty with the duty stream, and clear errors."""

from __future__ import annotations

import time

import numpy as np
import pytest
import serial

from cellbot import protocol as p
from cellbot.sim.avr_firmware import AvrFirmware, AvrFirmwarePty, HarnessError
from tests.firmware.conftest import SIMAVR_BUILT


def test_missing_build_is_a_clear_error(tmp_path):
    with pytest.raises(HarnessError, match="missing; build it with `make firmware harness`"):
        AvrFirmware(elf_path=tmp_path / "nothing.elf")


def test_time_only_moves_forward(firmware):
    firmware.advance_to(0.01)
    with pytest.raises(ValueError, match="time only moves forward"):
        firmware.advance_to(0.005)


@pytest.mark.simavr
@pytest.mark.skipif(not SIMAVR_BUILT, reason="firmware or harness not built")
def test_realtime_pty_answers_pyserial_and_streams_duties():
    """A fresh pty per run; bounded waits only, nothing asserted about how long things took."""
    with AvrFirmwarePty() as fw:
        assert fw.path.startswith("/dev/pts/")
        with serial.Serial(fw.path, 500000, timeout=0.1) as port:
            decoder, got = p.StreamDecoder(), []
            deadline = time.monotonic() + 10
            port.write(p.encode(p.Hello(), 1))
            while not any(isinstance(m.message, p.Info) for m in got) and time.monotonic() < deadline:
                got += [x for x in decoder.feed(port.read(256)) if isinstance(x, p.Packet)]
                if not any(isinstance(m.message, p.Info) for m in got):  # lost while booting: again, as the link does
                    port.write(p.encode(p.Hello(), 1))
            assert any(isinstance(m.message, p.Info) for m in got)
            port.write(p.encode(p.SetStatic(bx=0.5, by=0.0, bz=0.0), 2))
            t, d = np.empty(0), np.empty((0, 6))
            while time.monotonic() < deadline and not (d[:, 0] > 0).any():
                time.sleep(0.02)
                tt, dd = fw.read_duties()
                t, d = np.concatenate([t, tt]), np.concatenate([d, dd])
            assert np.isclose(d[:, 0], 128 / 255).any()  # +X at half duty
            assert (np.diff(t) >= 0).all()
        stats = fw.stats()
        assert stats.synthesis.count > 0 and stats.uart_rx.count > 0
