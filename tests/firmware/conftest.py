"""Fixtures of the firmware tests: the real firmware in simavr, started fresh per test.

Every test runs on the Makefile's ELF and on the one PlatformIO builds (`make firmware-pio`),
so the lab's build command is held to the same tests.
"""

from __future__ import annotations

import pytest

from cellbot.sim.avr_firmware import FIRMWARE_PATH, HARNESS_PATH, AvrFirmware

SIMAVR_BUILT = FIRMWARE_PATH.is_file() and HARNESS_PATH.is_file()
PIO_FIRMWARE_PATH = FIRMWARE_PATH.parent / "pio" / "ci" / "firmware.elf"


@pytest.fixture(params=[FIRMWARE_PATH, PIO_FIRMWARE_PATH], ids=["make", "pio"])
def firmware(request):
    """A freshly reset Mega running the firmware ELF, in lockstep."""
    if not (request.param.is_file() and HARNESS_PATH.is_file()):
        pytest.skip(f"{request.param.name} or the simavr harness not built: run `make firmware firmware-pio harness`")
    fw = AvrFirmware(elf_path=request.param)
    yield fw
    fw.close()
