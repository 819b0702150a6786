"""Fixtures of the firmware tests: the real firmware in simavr, started fresh per test."""

from __future__ import annotations

import pytest

from cellbot.sim.avr_firmware import FIRMWARE_PATH, HARNESS_PATH, AvrFirmware

SIMAVR_BUILT = FIRMWARE_PATH.is_file() and HARNESS_PATH.is_file()


@pytest.fixture
def firmware():
    """A freshly reset Mega running the firmware ELF, in lockstep."""
    if not SIMAVR_BUILT:
        pytest.skip("firmware ELF or simavr harness not built: run `make firmware harness`")
    fw = AvrFirmware()
    yield fw
    fw.close()
