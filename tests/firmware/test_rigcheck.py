"""`cellbot rig check`: the conformance suite passes against the real firmware (simavr) and the
Python emulator, fails (in the right section) against drivers that break the SPEC, and refuses
bad command lines with a clear error."""

from __future__ import annotations

import pytest

from cellbot import protocol as p
from cellbot.cli import main
from cellbot.rigcheck import BackendLink, run_suite
from cellbot.sim.emulator import FirmwareEmulator


@pytest.mark.simavr
def test_suite_passes_in_full_against_the_real_firmware(firmware):
    report = run_suite(BackendLink(firmware))
    assert report.passed, report.text()
    assert set(report.sections()) == {"4", "5", "6", "7.4", "8", "9"}
    assert len(report.checks) >= 45


def test_suite_passes_in_full_against_the_python_emulator():
    report = run_suite(BackendLink(FirmwareEmulator()))
    assert report.passed, report.text()


class _NoWatchdog(FirmwareEmulator):
    """A driver that forgets the command watchdog."""

    def _trip_watchdog(self) -> None:
        self._last_feed_tick = self._tick


class _AcceptsNaN(FirmwareEmulator):
    """A driver that NACKs NaN with the wrong code."""

    def _nack(self, seq, msg_id, error) -> None:
        super()._nack(seq, msg_id, p.ErrorCode.OUT_OF_RANGE if error == p.ErrorCode.NOT_FINITE else error)


class _Silent(FirmwareEmulator):
    """A driver that never answers."""

    def _send(self, msg) -> None:
        pass


@pytest.mark.parametrize(
    "driver, failing_section",
    [(_NoWatchdog, "5"), (_AcceptsNaN, "4"), (_Silent, "9")],
    ids=["no watchdog", "wrong NACK code", "silent"],
)
def test_suite_fails_the_section_a_broken_driver_breaks(driver, failing_section):
    report = run_suite(BackendLink(driver()))
    assert not report.passed
    assert not report.section_passed(failing_section), report.text()
    assert "FAIL" in report.text()


def test_cli_refuses_a_missing_port_with_a_clear_error(capsys):
    assert main(["rig", "check", "--port", "/nonexistent/ttyX"]) == 2
    err = capsys.readouterr().err
    assert "cannot open /nonexistent/ttyX" in err and "check the port name" in err


def test_cli_refuses_a_bad_baud_rate(capsys):
    assert main(["rig", "check", "--port", "/dev/null", "--baud", "0"]) == 2
    assert "--baud is 0" in capsys.readouterr().err
