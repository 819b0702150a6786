"""The Python emulator passes the SPEC conformance suite (`cellbot rig check`), run in lockstep simulated time."""

from cellbot.rigcheck import BackendLink, run_suite
from cellbot.sim.emulator import FirmwareEmulator


def test_emulator_passes_every_conformance_check():
    report = run_suite(BackendLink(FirmwareEmulator()))
    assert report.passed, report.text()
    assert len(report.checks) >= 40  # the whole suite ran, not a stub of it
