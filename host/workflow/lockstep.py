"""The simulated rig in lockstep with the live stack's own node code: fast, exact, headless.

The same node step functions as `cellbot up` (PX4's SITL runs the same modules), in
one process, over an in-process bus (cellbot.bus.local_bus) whose clock is the
simulator's, so a run is deterministic and goes as fast as the CPU allows:

    simulated camera --Frame--> VisionNode --Detection--> EstimatorNode --RobotState-->
    workflow (the Experiment the controller node runs for a job) --FieldRequest-->
    LinkNode (CommandGate, DriverSession) --bytes--> firmware back end --duties--> physics

The simulator plays the camera, as in `cellbot sim`: it renders only the window it
sends (cellbot.vision.tracking_window steered by vision's Detections, as a camera
ROI), of the rig's [camera] track_window_px, or of vision's roi_px when the rig
sends whole frames. The window stays where vision last found the cellbot while
vision still searches there (fewer than [vision] reacquire_after_frames misses);
whole frames when vision searches the whole field; no overview frames (nobody
watches). A period costs a few milliseconds, mostly physics and
vision. The workflow's commands go out as the controller node's own
FieldRequest (cellbot.nodes.controller.field_request), and its observations are
the controller node's (cellbot.workflow.bus_session.observation_from_state) with
the simulator's ground truth added.
"""

from __future__ import annotations

import dataclasses
import math
import sys

import numpy as np

from ..bus.local_bus import LocalBus
from ..bus.messages import Detection, FieldRequest, FirmwareStatus, Frame, RobotState
from ..control.command import FieldCommand
from ..nodes.controller import field_request
from ..nodes.estimator import EstimatorNode
from ..nodes.link import LinkNode
from ..nodes.vision import VisionNode
from ..sim.rig import SimulatedRig
from ..sim.scenario import load_default
from ..vision.tracking_window import Region, TrackingWindow
from .bus_session import observation_from_state
from .interrupts import HeldInterrupts
from .session import Observation

HANDSHAKE_TIMEOUT_S = 2.0
REPLY_STEP_S = 0.002  # firmware replies land within this much simulated time (SPEC: 5 ms)
COMMAND_SOURCE = "controller"  # the workflow plays the controller node's part


class LockstepError(RuntimeError):
    """The simulated rig cannot be driven (no handshake, refused driver)."""


class SimulatedPort:
    """The firmware back end's UART as the pyserial port the link node reads and writes."""

    def __init__(self, sim: SimulatedRig):
        self._sim = sim
        self._received = b""

    @property
    def in_waiting(self) -> int:
        self._received += self._sim.read()
        return len(self._received)

    def read(self, size: int) -> bytes:
        data, self._received = self._received[:size], self._received[size:]
        return data

    def write(self, data: bytes) -> int:
        self._sim.write(data)
        return len(data)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


class LockstepRig:
    """A simulated rig driven one control period at a time through the node code (the workflow's RigSession)."""

    def __init__(self, rig_config, scenario=None, *, firmware: str = "python", seed: int | None = None):
        """`scenario`: a cellbot.sim.scenario.Scenario, None for the default one."""
        if scenario is None:
            scenario = load_default()
        self.config = rig_config
        self.dt_s = rig_config.control.dt_s
        self.sim = SimulatedRig.from_scenario(scenario, firmware=firmware, seed=seed)
        self.frame_period_s = 1.0 / scenario.camera.frame_rate_hz
        self.sensor = Region(0, 0, scenario.camera.width_px, scenario.camera.height_px)
        self.bus = LocalBus(rig_config.bus, clock_ns=lambda: round(self.sim.time_s * 1e9))
        self.window = TrackingWindow(
            rig_config.camera.track_window_px or rig_config.vision.roi_px, full_frame_every=sys.maxsize
        )
        self.frames = self.bus.publisher(Frame)
        self.detections = self.bus.subscribe(Detection, newest_only=True)
        self.states = self.bus.subscribe(RobotState, newest_only=True)
        self.firmware = self.bus.subscribe(FirmwareStatus, newest_only=True)
        self.commands = self.bus.publisher(FieldRequest)
        simulated_port = dataclasses.replace(rig_config.serial, port="lockstep")
        self.link = LinkNode(
            dataclasses.replace(rig_config, serial=simulated_port),
            self.bus,
            open_port=lambda name, baud: SimulatedPort(self.sim),
        )
        self.vision, self.estimator = VisionNode(rig_config, self.bus), EstimatorNode(rig_config, self.bus)
        for node in (self.link, self.vision, self.estimator):
            node.setup()
        self.driver_state = "UNKNOWN"
        self._seen_px: tuple[float, float] | None = None  # where vision last found the cellbot (sensor px)
        self._state: RobotState | None = None
        self._next_frame_s = 0.0
        self.interrupts = HeldInterrupts().install()  # Ctrl-C lands between periods, never inside one
        try:
            self._handshake()
            self.interrupts.check()
        except BaseException:
            self.interrupts.restore()
            self.sim.close()  # the avr back end runs a harness process
            raise
        self._take_frames(self.sim.time_s)
        self._observe()

    @property
    def time_s(self) -> float:
        return self.sim.time_s

    @property
    def contacts(self) -> int:
        """Times the cellbot touched an obstacle cell so far (the physics' count)."""
        return self.sim.physics.contacts

    def full_frame(self):
        """The whole sensor's frame now, as the camera sees it (None: dropped), e.g. to find obstacles in."""
        return self.sim.frame(None)

    def observe(self) -> Observation:
        """The newest observation (at the start of the coming period)."""
        return self._last

    def apply(self, command: FieldCommand) -> None:
        """The command for the coming period, as the controller node publishes it; the link sends it."""
        self.commands.put(field_request(command, COMMAND_SOURCE, "workflow"))
        self._serve_link()

    def tick(self) -> Observation:
        """Advance one control period; frames are taken at the camera's rate."""
        end_s = self.time_s + self.dt_s
        while self.time_s < end_s - 1e-12:
            step_end = min(end_s, max(self._next_frame_s, self.time_s + REPLY_STEP_S))
            self.sim.step(step_end - self.time_s)
            self._serve_link()
            self._take_frames(step_end)
        obs = self._observe()
        self.interrupts.check()
        return obs

    def close(self) -> None:
        try:
            self.link.teardown()  # STOP, as the live link does on shutdown
            self.sim.step(REPLY_STEP_S)
        finally:
            try:
                self.bus.close()
                self.sim.close()
            finally:
                self.interrupts.restore()
        self.interrupts.check()  # a Ctrl-C held while closing still stops the run

    def __enter__(self) -> LockstepRig:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- internals ---------------------------------------------------------

    def _handshake(self) -> None:
        deadline = self.time_s + HANDSHAKE_TIMEOUT_S
        self._serve_link()
        while not self.link.session.connected:
            if self.link.session.state == "refused":
                raise LockstepError(f"the simulated driver was refused: {self.link.session.detail}")
            if self.time_s >= deadline:
                raise LockstepError(f"no INFO from the simulated driver within {HANDSHAKE_TIMEOUT_S} s")
            self.sim.step(REPLY_STEP_S)
            self._serve_link()

    def _observe(self) -> Observation:
        """What the controller node steps on now (the newest state; found only if it came since the last
        observation), with the simulator's truth."""
        new = self.states.get(0)
        self._state = new or self._state
        obs = observation_from_state(self._state, self.bus.clock_ns(), self.driver_state, new=new is not None)
        self._last = dataclasses.replace(obs, true_position_um=np.array(self.sim.position_um, dtype=float))
        return self._last

    def _serve_link(self) -> None:
        self.link.process_pending()
        status = self.firmware.get(0)
        if status is not None and status.state != "UNKNOWN":
            self.driver_state = status.state

    def _take_frames(self, until_s: float) -> None:
        while self._next_frame_s <= until_s + 1e-9:
            self._camera_frame(self._next_frame_s)
            self._next_frame_s += self.frame_period_s

    def _camera_frame(self, t_s: float) -> None:
        """Render the window the camera sends now and run it through vision and the estimator."""
        detection = self.detections.get(0)
        if detection is not None:
            if detection.found:
                self._seen_px = (detection.x_px, detection.y_px)
            near = detection.found or detection.lost_frames < self.config.vision.reacquire_after_frames
            self.window.observe(near and self._seen_px is not None, *(self._seen_px or (math.nan, math.nan)))
        r = self.window.next_region(self.sensor)
        pixels = self.sim.frame(None if r == self.sensor else (r.x, r.y, r.width, r.height))
        if pixels is None:  # the camera dropped it: nothing on the bus, as at the rig
            return
        self.frames.put(Frame(round(t_s * 1e9), 0, pixels, r.x, r.y))
        self.vision.process_pending()
        self.estimator.process_pending()
