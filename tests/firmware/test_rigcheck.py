"""`cellbot rig check`: the conformance suite passes in full against the real firmware (simavr) and
the Python emulator, for the default configuration and non-default ones; fails (in the right
section) against drivers that break the SPEC, among them mutants of the field synthesis; and
refuses bad command lines with a clear error."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from cellbot import protocol as p
from cellbot.cli import main
from cellbot.rigcheck import NOT_VERIFIED, BackendLink, run_suite
from cellbot.sim.emulator import FirmwareEmulator

# short and long watchdog, small amplitude_max (with another wiring and chirality), large f_max
CONFIGS = {
    "short watchdog, small amplitude_max": replace(
        p.DEFAULT_CONFIG, watchdog_timeout_ms=50, telemetry_period_ms=250, amplitude_max=0.05, chirality=-1,
        coil_gain=(0.5, 0.75, 1.0, 1.0, 0.25, 0.875), coil_sign=(1, -1, -1, 1, 1, 0)),
    "long watchdog": replace(p.DEFAULT_CONFIG, watchdog_timeout_ms=5000, telemetry_period_ms=20),
    "large f_max": replace(p.DEFAULT_CONFIG, f_max_hz=100.0, telemetry_period_ms=200),
}


def _configured(backend, config: p.SetConfig | None):
    """The driver with `config` in RAM (SET_CONFIG before the suite starts), as a Link."""
    link = BackendLink(backend)
    if config is not None:
        link.send(p.encode(config, 60000))
        link.receive(0.01)
    return link


def _assert_full_pass(report):
    assert report.passed, report.text()
    assert report.verdict() == "PASS"
    assert set(report.sections()) == {"4", "5", "6", "7", "7.4", "8", "9"}
    assert len(report.checks) >= 60


@pytest.mark.simavr
def test_suite_passes_in_full_against_the_real_firmware(firmware):
    _assert_full_pass(run_suite(BackendLink(firmware)))


@pytest.fixture
def makefile_firmware():
    """The Makefile's ELF only: the configurations exercise behaviour, and the PlatformIO ELF (same
    sources) already runs the whole suite in the default configuration above."""
    from cellbot.sim.avr_firmware import AvrFirmware

    from .conftest import SIMAVR_BUILT

    if not SIMAVR_BUILT:
        pytest.skip("firmware ELF or simavr harness not built: run `make firmware harness`")
    with AvrFirmware() as fw:
        yield fw


@pytest.mark.simavr
@pytest.mark.slow
@pytest.mark.parametrize("config", CONFIGS.values(), ids=CONFIGS.keys())
def test_suite_passes_in_full_against_the_real_firmware_configured(makefile_firmware, config):
    _assert_full_pass(run_suite(_configured(makefile_firmware, config)))


@pytest.mark.parametrize("config", [None, *CONFIGS.values()], ids=["default", *CONFIGS.keys()])
def test_suite_passes_in_full_against_the_python_emulator(config):
    report = run_suite(_configured(FirmwareEmulator(), config))
    _assert_full_pass(report)
    if config is not None and config.f_max_hz == 100.0:  # nothing above f_max to refuse: said so, not left out
        assert any(c.outcome == "not applicable" and "f_max" in c.name for c in report.checks)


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


class _NoSynthesis(FirmwareEmulator):
    """Answers everything, drives nothing."""

    def _coil_duties(self, field):
        return np.zeros((len(field), 6))


class _ChiralityFlip(FirmwareEmulator):
    """Rolls the other way round from what its chirality says."""

    def _field_at(self, phases):
        field = super()._field_at(phases)
        field[:, :2] *= -1
        return field


class _SwappedCoilPair(FirmwareEmulator):
    """+X and +Y wired to each other's outputs."""

    def _coil_duties(self, field):
        return super()._coil_duties(field)[:, [2, 1, 0, 3, 4, 5]]


class _FrequencyError(FirmwareEmulator):
    """Synthesises 1 % fast."""

    def _phase_increment(self, frequency_hz):
        return super()._phase_increment(frequency_hz * 1.01)


class _LateWatchdog(FirmwareEmulator):
    """Turns the coils off 50 ms after the watchdog timeout."""

    def _watchdog_ticks(self):
        return super()._watchdog_ticks() + self._ticks(50)


class _ExtraStatus(FirmwareEmulator):
    """Sends a STATUS after every ACK besides the periodic ones."""

    def _send(self, msg) -> None:
        super()._send(msg)
        if isinstance(msg, p.Ack):
            super()._send(self.status_message())


class _ForgetsSavedConfig(FirmwareEmulator):
    """ACKs SAVE_CONFIG but keeps nothing: a restart boots with the defaults."""

    def __init__(self):
        super().__init__()
        self._storage.save = lambda config: None


class _NoFieldSample(FirmwareEmulator):
    """A conforming driver without the FIELD_SAMPLE capability."""

    def _info(self):
        return replace(super()._info(), capabilities=int(p.Capability.ROLLING | p.Capability.STATIC | p.Capability.CONFIG_PERSIST))


@pytest.mark.parametrize(
    "driver, failing_section",
    [(_NoWatchdog, "5"), (_AcceptsNaN, "4"), (_Silent, "9"), (_NoSynthesis, "7"), (_ChiralityFlip, "7"),
     (_SwappedCoilPair, "7"), (_FrequencyError, "7"), (_LateWatchdog, "7"), (_ExtraStatus, "8"),
     (_ForgetsSavedConfig, "5")],
    ids=["no watchdog", "wrong NACK code", "silent", "no synthesis", "chirality flip", "swapped coil pair",
         "1 % frequency error", "50 ms watchdog overrun", "extra STATUS", "forgets the saved config"],
)
def test_suite_fails_the_section_a_broken_driver_breaks(driver, failing_section):
    report = run_suite(BackendLink(driver()))
    assert not report.passed
    assert report.verdict() == "FAIL"
    assert not report.section_passed(failing_section), report.text()
    assert "FAIL" in report.text()


def test_a_driver_without_field_sample_is_never_called_fully_conforming():
    report = run_suite(BackendLink(_NoFieldSample()))
    section_7 = report.sections()["7"]
    assert section_7 and all(c.outcome == NOT_VERIFIED for c in section_7)
    assert not report.passed and report.verdict() == "NOT FULLY VERIFIED"
    assert "section 7 not verified" in report.text()
    doc = json.loads(report.as_json())
    assert doc["format"] == "cellbot-rig-check" and doc["verdict"] == "NOT FULLY VERIFIED"
    assert {c["outcome"] for c in doc["checks"]} == {"pass", NOT_VERIFIED}
    assert doc["host"]["answers"] >= 200 and "load_1min" in doc["host"]


def test_cli_refuses_a_missing_port_with_a_clear_error(capsys):
    assert main(["rig", "check", "--port", "/nonexistent/ttyX"]) == 2
    err = capsys.readouterr().err
    assert "cannot open /nonexistent/ttyX" in err and "check the port name" in err


def test_cli_refuses_a_bad_baud_rate(capsys):
    with pytest.raises(SystemExit) as exit_:  # argparse's exit for a bad option
        main(["rig", "check", "--port", "/dev/null", "--baud", "0"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "--baud" in err and "0" in err and len(err.strip().splitlines()) == 1

