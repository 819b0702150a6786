"""The simulated rig in lockstep with the host's own cores: fast, exact, headless.

One control period = the host's bytes to the firmware back end (the real
protocol through the host's DriverSession), the firmware and physics advanced
in simulated time, the camera frame rendered and run through the host's vision
tracker, pixel->stage calibration and state estimator. Nothing is shortcut: a
wrong coil sign, heading convention or calibration shows up here as it would
at the rig. Only the camera renders the tracking window (like a camera ROI)
once the cellbot is acquired, which makes a period cost about a millisecond.
"""

from __future__ import annotations

import math

import numpy as np

from cellbot import protocol as p
from cellbot.control.command import FieldCommand
from cellbot.estimation import StateEstimator
from cellbot.link.session import DriverSession, Nacked, Refused, Telemetry
from cellbot.vision.calibration import PixelToStage
from cellbot.vision.tracker import CellbotTracker
from cellbot.workflow.session import Observation

from .rig import SimulatedRig

HANDSHAKE_TIMEOUT_S = 2.0
REPLY_STEP_S = 0.002  # firmware replies land within this much simulated time (SPEC: 5 ms)


class LockstepError(RuntimeError):
    """The simulated rig cannot be driven (no handshake, refused driver)."""


class LockstepRig:
    """A simulated rig driven one control period at a time (the workflow's RigSession)."""

    def __init__(self, rig_config, scenario, *, firmware: str = "python", seed: int | None = None):
        self.config = rig_config
        self.dt_s = rig_config.control.dt_s
        self.sim = SimulatedRig.from_scenario(scenario, firmware=firmware, seed=seed)
        self.frame_period_s = 1.0 / scenario.camera.frame_rate_hz
        self.frame_size = (scenario.camera.width_px, scenario.camera.height_px)
        self.session = DriverSession()
        self.tracker = CellbotTracker.from_settings(rig_config.vision)
        self.calibration = PixelToStage.from_settings(rig_config.calibration)
        self.estimator = StateEstimator.from_settings(rig_config.estimator)
        self.nacks: list[str] = []
        self.driver_state = "UNKNOWN"
        self._next_frame_s = 0.0
        self._last: Observation  # the first frame is taken below
        self._handshake()
        self._take_frames(self.sim.time_s)

    @property
    def time_s(self) -> float:
        return self.sim.time_s

    def observe(self) -> Observation:
        return self._last

    def apply(self, command: FieldCommand) -> None:
        """Send the command for the coming period (STOP when the field is off)."""
        message: p.Message
        if command.is_field_off or not math.isfinite(command.frequency_hz):
            message = p.Stop()
        else:
            message = p.SetRolling(
                frequency_hz=command.frequency_hz,
                heading_rad=command.heading_rad,
                amplitude=command.amplitude,
            )
        self.sim.write(self.session.send(message, self.time_s))

    def tick(self) -> Observation:
        """Advance one control period; frames are taken at the camera's rate."""
        end_s = self.time_s + self.dt_s
        while self.time_s < end_s - 1e-12:
            step_end = min(end_s, max(self._next_frame_s, self.time_s + REPLY_STEP_S))
            self.sim.step(step_end - self.time_s)
            self._exchange()
            self._take_frames(step_end)
        return self._last

    def close(self) -> None:
        try:
            self.sim.write(self.session.send(p.Stop(), self.time_s))
            self.sim.step(REPLY_STEP_S)
        finally:
            self.sim.close()

    def __enter__(self) -> LockstepRig:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- internals ---------------------------------------------------------

    def _handshake(self) -> None:
        self.sim.write(self.session.open(self.time_s))
        deadline = self.time_s + HANDSHAKE_TIMEOUT_S
        while not self.session.connected:
            if self.time_s >= deadline:
                raise LockstepError(f"no INFO from the simulated driver within {HANDSHAKE_TIMEOUT_S} s")
            self.sim.step(REPLY_STEP_S)
            self._exchange()

    def _exchange(self) -> None:
        out, events = self.session.receive(self.sim.read(), self.time_s)
        more, late = self.session.poll(self.time_s)
        if out + more:
            self.sim.write(out + more)
        for event in events + late:
            if isinstance(event, Refused):
                raise LockstepError(f"the simulated driver was refused: {event.reason}")
            if isinstance(event, Telemetry):
                self.driver_state = p.State(event.status.state).name
            elif isinstance(event, Nacked):
                self.nacks.append(f"{event.message.DEF.name}: {event.error}")

    def _take_frames(self, until_s: float) -> None:
        while self._next_frame_s <= until_s + 1e-9:
            self._observe_frame(self._next_frame_s)
            self._next_frame_s += self.frame_period_s

    def _observe_frame(self, t_s: float) -> None:
        roi = self._roi()
        pixels = self.sim.frame(roi)
        found = False
        position = None
        if pixels is not None:
            x0, y0 = (roi[0], roi[1]) if roi else (0, 0)
            track = self.tracker.update(pixels, x0, y0)
            if track.found:
                found = True
                position = tuple(self.calibration.transform((track.x_px, track.y_px)))
        state = self.estimator.update(t_s, position)
        self._last = Observation(
            t_s=t_s,
            position_um=np.array([state.x_um, state.y_um]),
            velocity_um_s=np.array([state.vx_um_s, state.vy_um_s]),
            valid=state.valid,
            found=found,
            true_position_um=np.array(self.sim.position_um, dtype=float),
            driver_state=self.driver_state,
        )

    def _roi(self):
        """The tracking window around the last detection, clipped to the sensor; None for a full frame."""
        last = self.tracker.last_xy
        if last is None or self.tracker.lost_frames >= self.tracker.reacquire_after_frames:
            return None
        side = self.tracker.roi_px
        width, height = self.frame_size
        x0 = int(min(max(last[0] - side / 2, 0), width - side))
        y0 = int(min(max(last[1] - side / 2, 0), height - side))
        return (x0, y0, side, side)
