"""Finding the firmware ELF and the simavr harness: environment variables, a checkout's builds, or a clear error."""

from __future__ import annotations

import pytest

from cellbot.sim import avr_firmware
from cellbot.sim.avr_firmware import ELF_ENV, HARNESS_ENV, HarnessError, firmware_elf, harness_executable

LOOKUPS = [
    (firmware_elf, ELF_ENV, "FIRMWARE_PATH", "make firmware"),
    (harness_executable, HARNESS_ENV, "HARNESS_PATH", "make harness"),
]


@pytest.fixture
def installed(tmp_path, monkeypatch):
    """This module as an installed package sees it: no source tree above it, no variables set."""
    monkeypatch.setattr(avr_firmware, "CHECKOUT", tmp_path / "site-packages")
    monkeypatch.setattr(avr_firmware, "FIRMWARE_PATH", tmp_path / "site-packages" / "cellbot.elf")
    monkeypatch.setattr(avr_firmware, "HARNESS_PATH", tmp_path / "site-packages" / "harness")
    monkeypatch.delenv(ELF_ENV, raising=False)
    monkeypatch.delenv(HARNESS_ENV, raising=False)
    return tmp_path


@pytest.mark.parametrize("lookup, env, _, build", LOOKUPS, ids=["elf", "harness"])
def test_an_installed_package_says_how_to_build_and_point_to_the_file(installed, lookup, env, _, build):
    with pytest.raises(
        HarnessError, match=rf"installed without its source tree; build it with `{build}`.*\${env}"
    ):
        lookup()


@pytest.mark.parametrize("lookup, env, _, build", LOOKUPS, ids=["elf", "harness"])
def test_the_environment_variable_names_the_build(installed, monkeypatch, lookup, env, _, build):
    built = installed / "elsewhere" / "build.out"
    built.parent.mkdir()
    built.write_bytes(b"\x7fELF")
    monkeypatch.setenv(env, str(built))
    assert lookup() == built
    monkeypatch.setenv(env, str(installed / "missing"))
    with pytest.raises(HarnessError, match=rf"missing; \${env} names no file"):
        lookup()


@pytest.mark.parametrize("lookup, env, constant, build", LOOKUPS, ids=["elf", "harness"])
def test_a_checkout_uses_its_build_or_says_which_make_target_builds_it(
    installed, monkeypatch, lookup, env, constant, build
):
    checkout = installed / "checkout"
    (checkout / "firmware").mkdir(parents=True)
    built = checkout / "build.out"
    monkeypatch.setattr(avr_firmware, "CHECKOUT", checkout)
    monkeypatch.setattr(avr_firmware, constant, built)
    with pytest.raises(
        HarnessError, match=rf"missing; build it with `{build}` in {checkout}, or set \${env}"
    ):
        lookup()
    built.write_bytes(b"\x7fELF")
    assert lookup() == built


def test_the_back_end_reports_a_missing_build_before_starting_anything(installed):
    with pytest.raises(HarnessError, match="installed without its source tree"):
        avr_firmware.AvrFirmware()
    harness = installed / "harness"
    harness.write_bytes(b"")
    with pytest.raises(
        HarnessError, match="firmware ELF .* is missing; build it with `make firmware harness`"
    ):
        avr_firmware.AvrFirmware(elf_path=installed / "nope.elf", harness_path=harness)
