"""A simulated rig: coil-driver firmware + cellbot physics + microscope camera.

`SimulatedRig` is the lockstep composition (tests and experiments drive it step
by step in simulated time): the firmware back end turns host bytes into coil
duties, the physics moves the cellbot with the field those duties make, and the
renderer draws the frame a camera would see. `RealTimeRunner` paces the same
rig with the wall clock, serves the firmware's UART on a pty for the unchanged
host link, and hands each camera frame to `on_frame(frame, t_ns)`: the seam
where a bus publisher plugs in. `LockstepRunner` serves the same pty and frames
in simulated time instead, stepping only when the host has done its part of a
step (`cellbot up` with `[supervisor] clock = "simulated"`).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable

import numpy as np

from .clock import Clock, RealTimeClock
from .emulator import FirmwareEmulator
from .pty_port import PtyPort

FIRMWARE_BACKENDS = ("python", "avr")


class BackendUnavailable(RuntimeError):
    """The requested firmware back end cannot run here (says what to install or build)."""


def make_backend(firmware: str, **options):
    """A firmware back end by name: 'python' (emulator) or 'avr' (real firmware in simavr)."""
    if firmware == "python":
        return FirmwareEmulator(**options)
    if firmware == "avr":
        try:
            from .avr_firmware import AvrFirmware, HarnessError
        except ImportError as exc:
            raise BackendUnavailable(
                f"the avr back end is not available ({exc}); use --firmware python"
            ) from None
        try:
            return AvrFirmware(**options)
        except HarnessError as exc:  # says what to build
            raise BackendUnavailable(f"{exc}, or use --firmware python") from None
    raise ValueError(f"firmware is {firmware!r}; choose one of {', '.join(FIRMWARE_BACKENDS)}")


class SimulatedRig:
    """Firmware back end, physics and renderer advanced together in simulated time."""

    def __init__(self, backend, physics, renderer):
        self.backend = backend
        self.physics = physics
        self.renderer = renderer

    @classmethod
    def from_scenario(cls, scenario, *, firmware: str = "python", seed: int | None = None, **backend_options):
        """Build every part from one scenario.

        `seed` overrides the scenario's seed (None keeps it); physics and camera
        draw from separate streams of it. The Python emulator synthesises at the
        scenario's `rig.field_update_hz`; the avr firmware at its own rate.
        """
        from .camera import MicroscopeRenderer
        from .physics import CellbotPhysics

        if firmware == "python":
            backend_options.setdefault("rate_hz", scenario.rig.field_update_hz)
        backend = make_backend(firmware, **backend_options)
        return cls(backend, CellbotPhysics(scenario, seed=seed), MicroscopeRenderer(scenario, seed=seed))

    @classmethod
    def following_driver(cls, scenario, *, seed: int | None = None):
        """Physics and camera moved by the field a real driver reports (`report` on the back end)."""
        from .camera import MicroscopeRenderer
        from .physics import CellbotPhysics
        from .reported_field import ReportedField

        backend = ReportedField(scenario.rig.field_update_hz)
        return cls(backend, CellbotPhysics(scenario, seed=seed), MicroscopeRenderer(scenario, seed=seed))

    @property
    def time_s(self) -> float:
        return self.backend.time_s

    @property
    def position_um(self):
        return self.physics.position_um

    def write(self, data: bytes) -> None:
        """Bytes from the host to the driver's UART."""
        self.backend.write(data)

    def read(self) -> bytes:
        """Bytes the driver sent since the last read."""
        return self.backend.read()

    def step(self, dt_s: float) -> None:
        """Advance firmware and physics by dt_s; the physics sees the duties the firmware produced."""
        if not dt_s >= 0:
            raise ValueError(f"dt_s is {dt_s}; a step moves simulated time forward (dt_s >= 0)")
        t_end_s = self.backend.time_s + dt_s
        t_s, duties = self.backend.advance_to(t_end_s)
        self.physics.advance(t_end_s, t_s, duties)

    def frame(self, roi=None):
        """The camera frame at the current position (uint8), or None if the camera dropped it."""
        return self.renderer.render(self.physics.position_um, roi)

    def close(self) -> None:
        self.backend.close()

    def __enter__(self) -> SimulatedRig:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class RealTimeRunner:
    """Runs a SimulatedRig against the wall clock, its UART served on a pty.

    One thread serves the port and steps the rig at least every `step_s`; a
    second renders frames every `frame_period_s` and calls `on_frame(frame,
    t_ns)`, t_ns on `clock` (without `on_frame` nothing is rendered: a full
    frame costs about a CPU core at 10 fps). Rendering runs beside serving, so
    a reply never waits for a whole frame, only for Python's GIL. Errors in
    either thread stop the runner and are raised again by `close()`.
    """

    def __init__(
        self,
        rig: SimulatedRig,
        *,
        frame_period_s: float = 0.1,
        on_frame: Callable[[np.ndarray, int], None] | None = None,
        clock: Clock | None = None,
        step_s: float = 0.001,
        serve_port: bool = True,
    ):
        if not frame_period_s > 0 or not step_s > 0:
            raise ValueError("frame_period_s and step_s must be > 0")
        self.rig = rig
        self.clock = clock or RealTimeClock()
        self.frame_period_s = frame_period_s
        self.step_s = step_s
        self.on_frame = on_frame
        self.port = PtyPort() if serve_port else None  # None: the back end has no UART (a followed driver)
        self.frames_rendered = 0
        self._stop = threading.Event()
        self._positions: queue.Queue = queue.Queue(maxsize=1)
        self._errors: list[BaseException] = []
        self._threads = [
            threading.Thread(target=self._guard, args=(loop,), name=name, daemon=True)
            for name, loop in self._loops()
        ]

    def _loops(self) -> list[tuple[str, Callable[[], None]]]:
        """The threads' loops by name: serving the port, and rendering when frames are wanted."""
        return [("sim-serial", self._serve)] + ([("sim-camera", self._render)] if self.on_frame else [])

    @property
    def path(self) -> str:
        """The pty to open as the coil driver's serial port ("" without one)."""
        return self.port.path if self.port is not None else ""

    def start(self) -> RealTimeRunner:
        for thread in self._threads:
            thread.start()
        return self

    @property
    def running(self) -> bool:
        return not self._stop.is_set()

    def stop(self) -> None:
        """Ask both threads to stop (safe from a signal handler); close() waits for them."""
        self._stop.set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the runner stops (error or close); True if it has stopped."""
        return self._stop.wait(timeout_s)

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop both threads (bounded wait) and close the pty; re-raise a thread's error. The rig stays open."""
        self.stop()
        for thread in self._threads:
            if thread.is_alive():
                thread.join(timeout_s)
        if self.port is not None:
            self.port.close()
        if self._errors:
            raise self._errors[0]

    def __enter__(self) -> RealTimeRunner:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def _guard(self, loop: Callable[[], None]) -> None:
        try:
            loop()
        except BaseException as exc:  # surfaced by close(); a silent dead thread would hide it
            self._errors.append(exc)
            self._stop.set()

    def _serve(self) -> None:
        start_ns, start_s = self.clock.now_ns(), self.rig.time_s
        next_frame_s = start_s
        while not self._stop.is_set():
            if self.port is None:
                self._stop.wait(self.step_s)
                data = b""
            else:
                data = self.port.receive(self.step_s)
            now_s = start_s + (self.clock.now_ns() - start_ns) * 1e-9
            self.rig.step(max(0.0, now_s - self.rig.time_s))
            if data:
                self.rig.write(data)
            if self.port is not None:
                self.port.send(self.rig.read())  # whole frames; also flushes what the pty did not take yet
            if self.on_frame is not None and now_s >= next_frame_s:
                next_frame_s += self.frame_period_s * (int((now_s - next_frame_s) / self.frame_period_s) + 1)
                self._offer_position(np.array(self.rig.position_um, dtype=float), self.clock.now_ns())

    def _offer_position(self, position_um: np.ndarray, t_ns: int) -> None:
        """Hand the newest position to the camera thread, replacing one it has not taken yet."""
        try:
            self._positions.get_nowait()
        except queue.Empty:
            pass
        self._positions.put_nowait((position_um, t_ns))

    def _render(self) -> None:
        while not self._stop.is_set():
            try:
                position_um, t_ns = self._positions.get(timeout=0.1)
            except queue.Empty:
                continue
            frame = self.rig.renderer.render(position_um)
            if frame is not None and self.on_frame is not None:
                self.frames_rendered += 1
                self.on_frame(frame, t_ns)


class LockstepRunner(RealTimeRunner):
    """Runs a SimulatedRig in simulated time, in lockstep with the host (PX4's lockstep SITL).

    At each step's time t it renders the frame due (and hands it to `on_frame(frame, t_ns)`), then
    `clock.step(t_ns, stopping)` publishes t and waits until every node following the clock has done
    its part (the link has written that step's bytes, the controller has answered the state); only
    then it takes the bytes the link wrote and advances firmware and physics to the next time someone
    waits for (`clock.next_due_ns()`, at least `min_step_s`, at most `step_s`, never past a frame;
    the link names its own due times, so an idle link does not hold a step to its 5 ms poll).
    Wall time plays no part: a loaded machine runs the same steps, only slower.
    """

    def __init__(
        self,
        rig: SimulatedRig,
        clock,
        *,
        frame_period_s: float = 0.1,
        on_frame: Callable[[np.ndarray, int], None] | None = None,
        step_s: float = 0.1,
        min_step_s: float = 0.001,
    ):
        """`clock`: the simulator's end of the bus clock (cellbot.bus.clock.ClockMaster)."""
        if not 0 < min_step_s <= step_s:
            raise ValueError("min_step_s must be > 0 and at most step_s")
        self.lockstep = clock
        self.min_step_ns = round(min_step_s * 1e9)
        super().__init__(rig, frame_period_s=frame_period_s, on_frame=on_frame, step_s=step_s)

    def _loops(self) -> list[tuple[str, Callable[[], None]]]:
        return [("sim-lockstep", self._serve)]

    def _serve(self) -> None:
        port = self.port
        assert port is not None  # a lockstep rig always serves its firmware's UART
        frame_period_ns, max_step_ns = round(self.frame_period_s * 1e9), round(self.step_s * 1e9)
        t_ns = next_frame_ns = round(self.rig.time_s * 1e9)
        while not self._stop.is_set():
            if self.on_frame is not None and t_ns >= next_frame_ns:
                frame = self.rig.frame()
                if frame is not None:
                    self.frames_rendered += 1
                    self.on_frame(frame, t_ns)
                next_frame_ns += frame_period_ns
            if not self.lockstep.step(t_ns, self._stop):
                return
            data = port.receive(0)
            if data:
                self.rig.write(data)
            due_ns = max(t_ns + self.min_step_ns, min(self.lockstep.next_due_ns(), t_ns + max_step_ns))
            next_ns = min(due_ns, next_frame_ns) if self.on_frame is not None else due_ns
            self.rig.step((next_ns - t_ns) * 1e-9)
            t_ns = next_ns
            port.send(self.rig.read())
