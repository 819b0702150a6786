"""`cellbot up` on a simulated rig starts `cellbot sim` itself and hands its pty to the link:
a scripted command reaches the simulator's firmware (Python emulator, and the real firmware
in simavr when its back end is built), on the wall clock and on the simulated one."""

import importlib.util
import os
import signal
import subprocess
import sys

import pytest

from cellbot.bus.messages import FirmwareStatus
from cellbot.bus.zenoh_bus import Bus, BusConfig

from .conftest import STARTUP_TIMEOUT_S, free_port, toml_text, wait_for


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
    router = f"tcp/127.0.0.1:{free_port()}"
    script = tmp_path / "script.toml"
    script.write_text(
        'format = "cellbot-command-script"\nversion = 1\n'
        "[[step]]\nduration_s = 60.0\nfrequency_hz = 3.0\nheading_rad = 1.0\n"
    )
    name = f"up{free_port()}"
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(
        toml_text(
            {
                "name": name,
                "simulated": True,
                "bus": {"router": router},
                "sim": {"firmware": firmware},
                "control": {"script": str(script)},
                "supervisor": {"nodes": ["link", "controller"], "clock": clock},
            }
        )
    )
    log = open(tmp_path / "up.log", "w")
    up = subprocess.Popen(
        [sys.executable, "-m", "cellbot.cli", "up", "--rig", str(rig_file)],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        wait_for(lambda: _listening(router) or up.poll() is not None, 30, "the router")
        with Bus(BusConfig(rig=name, router=router), "test") as bus:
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
                log.flush()
                raise AssertionError((tmp_path / "up.log").read_text()[-3000:]) from None
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGTERM)
            try:
                up.wait(20)
            except subprocess.TimeoutExpired:
                pass
        try:
            os.killpg(up.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        up.wait(10)
        log.close()


def _listening(router: str) -> bool:
    import socket

    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", int(router.rsplit(":", 1)[1]))) == 0
