"""The real coil-driver firmware (the ELF) in simavr, through sim/avr's harness.

`AvrFirmware` is the lockstep firmware back end (same interface as the Python
emulator): `write` queues host bytes for the UART, `advance_to` runs the
simulated ATmega2560 to a time and returns the coil duties of that interval,
`read` returns what the firmware sent. `AvrFirmwarePty` runs the same firmware
paced to the wall clock with UART0 on a pty (for the multi-process stack) and
hands out the pty path and the duty stream. The wire formats are documented in
sim/avr/README.md.
"""

from __future__ import annotations

import os
import re
import select
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, cast

import numpy as np

from .backend import DriverBackend

# Where the builds are: $CELLBOT_FIRMWARE_ELF / $CELLBOT_AVR_HARNESS when set, else a source checkout's
# build folders (an installed package has none: build in a checkout and point the variables there).
ELF_ENV, HARNESS_ENV = "CELLBOT_FIRMWARE_ELF", "CELLBOT_AVR_HARNESS"
BUILD_BOTH = "build it with `make firmware harness` in a cellbot checkout, or give the path of a built one"
CHECKOUT = Path(__file__).resolve().parents[1]  # the project root, when this file is in a source checkout
HARNESS_PATH = CHECKOUT / "sim" / "avr" / "build" / "cellbot-avr-harness"
FIRMWARE_PATH = CHECKOUT / "firmware" / "arduino_mega" / "build" / "cellbot.elf"
CPU_HZ = 16_000_000
DUTY_RECORD = np.dtype([("cycle", "<u8"), ("duty", "<f4", (6,))])  # 32 bytes, see sim/avr/README.md


class HarnessError(RuntimeError):
    """The harness is missing, did not answer in time, or the firmware crashed."""


@dataclass(frozen=True)
class IsrFigures:
    """Cycles of one interrupt vector as simavr counted them (entry and RETI included)."""

    count: int
    min: int
    max: int
    mean: float


@dataclass(frozen=True)
class HarnessStats:
    cycle: int
    synthesis_rate_hz: int
    synthesis: IsrFigures
    uart_rx: IsrFigures
    uart_udre: IsrFigures


def _parse_stats(line: str) -> HarnessStats:
    values = dict(item.split("=", 1) for item in line.split()[1:])

    def isr(name: str) -> IsrFigures:
        return IsrFigures(
            int(values[f"{name}_count"]),
            int(values[f"{name}_min"]),
            int(values[f"{name}_max"]),
            float(values[f"{name}_mean"]),
        )

    return HarnessStats(
        int(values["cycle"]),
        int(values["synthesis_rate_hz"]),
        isr("synthesis"),
        isr("uart_rx"),
        isr("uart_udre"),
    )


def firmware_elf() -> Path:
    """The coil-driver ELF to run: $CELLBOT_FIRMWARE_ELF, else the checkout's build (HarnessError says how)."""
    return _locate(ELF_ENV, FIRMWARE_PATH, "firmware ELF", "make firmware")


def harness_executable() -> Path:
    """The simavr harness: $CELLBOT_AVR_HARNESS, else the checkout's build (HarnessError says how)."""
    return _locate(HARNESS_ENV, HARNESS_PATH, "simavr harness", "make harness")


def _locate(env: str, built: Path, what: str, build: str) -> Path:
    given = os.environ.get(env, "")
    if given:
        return _require(Path(given).expanduser(), what, f"${env} names no file; point it at the {what}")
    if (CHECKOUT / "firmware").is_dir():
        return _require(built, what, f"build it with `{build}` in {CHECKOUT}, or set ${env} to one")
    raise HarnessError(
        f"no {what}: this cellbot is installed without its source tree; build it with `{build}` in a "
        f"cellbot checkout and set ${env} to the file"
    )


def _given(path: Path | str | None, what: str) -> Path | None:
    """An explicitly given build (None: not given, look it up)."""
    return None if path is None else _require(Path(path), what, BUILD_BOTH)


def _require(path: Path, what: str, fix: str) -> Path:
    if not path.is_file():
        raise HarnessError(f"the {what} {path} is missing; {fix}")
    return path


def _eeprom_args(config_path: Path | str | None) -> list[str]:
    return [] if config_path is None else ["--eeprom", str(Path(config_path))]


def _records(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    records = np.frombuffer(data, dtype=DUTY_RECORD)
    return records["cycle"] / CPU_HZ, records["duty"].astype(float)


class _Pipe:
    """Reads exactly what the harness answers, never waiting longer than `timeout_s`."""

    def __init__(self, fd: int, timeout_s: float):
        self.fd, self.timeout_s, self._buffer = fd, timeout_s, bytearray()

    def _fill(self, deadline: float) -> None:
        remaining = deadline - time.monotonic()
        ready, _, _ = select.select([self.fd], [], [], max(0.0, remaining))
        if not ready:
            raise HarnessError(f"the simavr harness did not answer within {self.timeout_s} s")
        chunk = os.read(self.fd, 1 << 16)
        if not chunk:
            raise HarnessError("the simavr harness exited")
        self._buffer += chunk

    def line(self) -> str:
        deadline = time.monotonic() + self.timeout_s
        while b"\n" not in self._buffer:
            self._fill(deadline)
        end = self._buffer.index(b"\n") + 1
        out, self._buffer = bytes(self._buffer[:end]), self._buffer[end:]
        return out.decode("ascii").strip()

    def exactly(self, n: int) -> bytes:
        deadline = time.monotonic() + self.timeout_s
        while len(self._buffer) < n:
            self._fill(deadline)
        out, self._buffer = bytes(self._buffer[:n]), self._buffer[n:]
        return out


class _Harness:
    """One harness process; stderr goes to a temporary file quoted in errors."""

    def __init__(self, args: list[str], timeout_s: float, pass_fds: tuple[int, ...] = ()):
        self._log = tempfile.TemporaryFile()
        self.process = subprocess.Popen(
            args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._log, pass_fds=pass_fds
        )
        self._stdin, self._stdout = cast(IO[bytes], self.process.stdin), cast(IO[bytes], self.process.stdout)
        self.pipe = _Pipe(self._stdout.fileno(), timeout_s)

    def send(self, text: str) -> None:
        try:
            self._stdin.write(text.encode("ascii"))
            self._stdin.flush()
        except BrokenPipeError:
            raise HarnessError(f"the simavr harness exited: {self.log()}") from None

    def log(self) -> str:
        self._log.seek(0)
        return self._log.read().decode(errors="replace")[-2000:]

    def close(self, timeout_s: float = 5.0) -> None:
        if self.process.poll() is None:
            try:
                self.send("q\n")
                self._stdin.close()
                self.process.wait(timeout_s)
            except (HarnessError, OSError, subprocess.TimeoutExpired):
                self.process.kill()
                self.process.wait(timeout_s)
        self._stdout.close()
        self._log.close()


class AvrFirmware(DriverBackend):
    """Lockstep back end: the firmware ELF on a simulated ATmega2560 at 16 MHz.

    Duties are sampled at the end of every synthesis interrupt (one sample per
    change); host bytes enter the UART at the line rate from the moment they
    are written. `timeout_s` bounds every exchange with the harness.
    `config_path`: the file the board's EEPROM lives in across runs (as the
    emulator's saved configuration; None: erased at every start). `elf_path`,
    `harness_path`: None looks them up (`firmware_elf`, `harness_executable`).
    """

    def __init__(
        self,
        *,
        elf_path: Path | str | None = None,
        harness_path: Path | str | None = None,
        timeout_s: float = 60.0,
        config_path: Path | str | None = None,
    ):
        args = [
            str(_given(harness_path, "simavr harness") or harness_executable()),
            "--mode",
            "lockstep",
            *_eeprom_args(config_path),
            str(_given(elf_path, "firmware ELF") or firmware_elf()),
        ]
        super().__init__()
        self._harness = _Harness(args, timeout_s)

    def write(self, data: bytes) -> None:
        if data:
            self._harness.send(f"w {bytes(data).hex()}\n")

    def advance_to(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        self._check_forward(t_s)
        self._harness.send(f"r {round(t_s * CPU_HZ)}\n")
        header = self._harness.pipe.line().split()
        if len(header) != 4 or header[0] not in ("ok", "crashed"):
            raise HarnessError(f"unexpected harness answer {header!r}: {self._harness.log()}")
        n_records, n_bytes = int(header[2]), int(header[3])
        times, duties = _records(self._harness.pipe.exactly(n_records * DUTY_RECORD.itemsize))
        self._out += self._harness.pipe.exactly(n_bytes)
        if header[0] == "crashed":
            raise HarnessError(f"the firmware crashed at cycle {header[1]}: {self._harness.log()}")
        self._time_s = float(t_s)
        # simavr may step past the target by one sleep interval (< 20 us); samples never pass t_s
        return np.minimum(times, self._time_s), duties

    def stats(self) -> HarnessStats:
        """Interrupt cycle figures since start."""
        self._harness.send("s\n")
        return _parse_stats(self._harness.pipe.line())

    def close(self) -> None:
        self._harness.close()

    def __enter__(self) -> AvrFirmware:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class AvrFirmwarePty:
    """The firmware paced to the wall clock (or free-running), UART0 on a pty.

    `path` is the serial port to open (a fresh pty per instance, so runs can
    go in parallel); `read_duties()` returns the duty records streamed since
    the last call, with simulated time. The harness waits for its reader when
    the duty pipe is full (a rolling field fills it in about a quarter of a
    second), so a caller that never reads duties passes `duties=False`.
    """

    def __init__(
        self,
        *,
        realtime: bool = True,
        elf_path: Path | str | None = None,
        harness_path: Path | str | None = None,
        timeout_s: float = 10.0,
        config_path: Path | str | None = None,
        duties: bool = True,
    ):
        read_fd, write_fd = os.pipe()
        duty_args = ["--duty-fd", str(write_fd)] if duties else []
        args = [
            str(_given(harness_path, "simavr harness") or harness_executable()),
            "--mode",
            "realtime" if realtime else "free",
            *duty_args,
            *_eeprom_args(config_path),
            str(_given(elf_path, "firmware ELF") or firmware_elf()),
        ]
        try:
            self._harness = _Harness(args, timeout_s, pass_fds=(write_fd,) if duties else ())
        finally:
            os.close(write_fd)
        self._duty_fd = read_fd
        os.set_blocking(read_fd, False)
        self._partial = b""
        match = re.fullmatch(r"pty (\S+)", self._harness.pipe.line())
        if not match:
            self.close()
            raise HarnessError("the harness did not report its pty")
        self.path = match.group(1)

    def read_duties(self) -> tuple[np.ndarray, np.ndarray]:
        data = self._partial
        while True:
            try:
                chunk = os.read(self._duty_fd, 1 << 16)
            except BlockingIOError:
                break
            if not chunk:
                break
            data += chunk
        whole = len(data) - len(data) % DUTY_RECORD.itemsize
        self._partial = data[whole:]
        return _records(data[:whole])

    def stats(self) -> HarnessStats:
        self._harness.send("s\n")
        return _parse_stats(self._harness.pipe.line())

    def close(self) -> None:
        self._harness.close()
        os.close(self._duty_fd)

    def __enter__(self) -> AvrFirmwarePty:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
