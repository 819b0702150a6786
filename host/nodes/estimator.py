"""The estimator node: every Detection -> one RobotState (position, filtered velocity).

Detections are queued, not thinned to the newest: the velocity filter needs
each one in order. The state carries the detection's (the frame's) time.
`EstimatorService` is the work itself, which the camera node runs in its own
process with [camera] inline_vision.
"""

from __future__ import annotations

from ..bus.messages import Detection, RobotState
from ..estimation import StateEstimator
from .base import HEARTBEAT_PERIOD_S, Node


class EstimatorNode(Node):
    NAME = "estimator"

    def setup(self) -> None:
        self.detections = self.bus.subscribe(Detection)
        self.estimator = EstimatorService(self.rig, self.bus)

    def step(self) -> None:
        self.detections.wait(timeout_s=HEARTBEAT_PERIOD_S)
        self.process_pending()

    def process_pending(self) -> None:
        """Every queued detection, in order; never waits."""
        for detection in self.detections.drain():
            self.process(detection)

    def process(self, detection: Detection) -> None:
        """One Detection -> one RobotState at the detection's (the frame's) time."""
        self.estimator.process(detection)
        self.detail = self.estimator.detail


class EstimatorService:
    """One Detection -> one RobotState on the bus, whichever process runs it."""

    def __init__(self, rig, bus):
        self.estimator = StateEstimator.from_settings(rig.estimator)
        self.publisher = bus.publisher(RobotState)
        self.detail = ""

    def process(self, detection: Detection) -> RobotState:
        position = (detection.x_um, detection.y_um) if detection.found else None
        state = self.estimator.update(detection.t_ns * 1e-9, position)
        message = RobotState(
            t_ns=detection.t_ns,
            x_um=state.x_um,
            y_um=state.y_um,
            vx_um_s=state.vx_um_s,
            vy_um_s=state.vy_um_s,
            valid=state.valid,
        )
        self.publisher.put(message)
        out_of_order = self.estimator.out_of_order
        self.detail = f"{out_of_order} out of order" if out_of_order else ""
        return message
