"""`cellbot up` on a simulated rig starts `cellbot sim` itself and hands its pty to the link:
a scripted command reaches the simulator's firmware (Python emulator, and the real firmware
in simavr when its back end is built), on the wall clock and on the simulated one."""

import importlib.util

import pytest

from cellbot.bus.messages import FirmwareStatus
from cellbot.bus.zenoh_bus import Bus

from .conftest import STARTUP_TIMEOUT_S, simulated_rig_up, wait_for


def avr_backend_missing() -> str:
    if importlib.util.find_spec("cellbot.sim.avr_firmware") is None:
        return "sim/avr_firmware.py does not exist yet (the simavr back end is not built)"
    try:
        from cellbot.sim.rig import BackendUnavailable, make_backend

        make_backend("avr").close()
    except (BackendUnavailable, OSError, RuntimeError) as exc:
        return f"the avr back end cannot run here: {exc}"
    return ""


@pytest.mark.parametrize("clock", ["wall", "simulated"])
@pytest.mark.parametrize("firmware", ["python", pytest.param("avr", marks=pytest.mark.simavr)])
def test_up_runs_the_simulator_and_drives_its_firmware(tmp_path, firmware, clock):
    if firmware == "avr" and (reason := avr_backend_missing()):
        pytest.skip(reason)
    script = tmp_path / "script.toml"
    script.write_text(
        'format = "cellbot-command-script"\nversion = 1\n'
        "[[step]]\nduration_s = 60.0\nfrequency_hz = 3.0\nheading_rad = 1.0\n"
    )
    extra = {
        "control": {"script": str(script)},
        "supervisor": {"nodes": ["link", "controller"], "clock": clock},
    }
    with simulated_rig_up(tmp_path, firmware=firmware, camera={}, extra=extra) as rig:
        with Bus(rig.bus, "test") as bus:
            status = bus.subscribe(FirmwareStatus, newest_only=True)

            def rolling():
                s = status.get(0.2)
                return (
                    s is not None and s.link == "connected" and s.state == "ACTIVE" and s.frequency_hz == 3.0
                )

            try:
                wait_for(
                    rolling, STARTUP_TIMEOUT_S, "the simulator's firmware to report the scripted command"
                )
            except AssertionError:
                raise AssertionError((tmp_path / "up.log").read_text()[-3000:]) from None
