"""A small stand-in for cellbot.learning.model.CellbotModel: affine disturbance, known exactly."""

from __future__ import annotations

import numpy as np


class AffineModel:
    """Stage velocity = gain_matrix u + (slope u + offset), std `std` everywhere; records the controls it
    was asked about."""

    def __init__(
        self,
        gain_matrix,
        slope=((0.0, 0.0), (0.0, 0.0)),
        offset=(0.0, 0.0),
        *,
        rig="testrig",
        velocity_unit="um/s",
        f_max_hz=5.0,
        std=0.1,
    ):
        self.gain_matrix = np.asarray(gain_matrix, dtype=float)
        self.std = std
        self.slope = np.asarray(slope, dtype=float)
        self.offset = np.asarray(offset, dtype=float)
        self.rig = rig
        self.velocity_unit = velocity_unit
        self.f_max_hz = f_max_hz
        self.calls: list[np.ndarray] = []

    def disturbance(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = np.asarray(u, dtype=float)
        self.calls.append(u.copy())
        return u @ self.slope.T + self.offset, np.full(u.shape, self.std)

    def velocity(self, u: np.ndarray) -> np.ndarray:
        """The true velocity of the plant this model describes exactly."""
        return self.gain_matrix @ u + self.slope @ u + self.offset


# A gain with rotation (about 95 degrees, as the lab data shows), unequal axes and a flip.
LAB_LIKE_GAIN = np.array([[-1.2, -14.0], [-12.5, 0.8]])


class HeadingBiasModel:
    """The simulator's kind of disturbance: a bias f b [cos(2 h + phase), sin(2 h + phase)] that turns
    twice as fast as the heading h, plus a flow. With b about half the rolling gain the velocity map
    is not convex in u: in some directions no steady command is fast (the strong_flow scenario)."""

    def __init__(
        self,
        gain_matrix,
        bias_um_per_cycle,
        phase_rad,
        flow_um_s,
        *,
        rig="testrig",
        velocity_unit="um/s",
        f_max_hz=5.0,
    ):
        self.gain_matrix = np.asarray(gain_matrix, dtype=float)
        self.bias = bias_um_per_cycle
        self.phase_rad = phase_rad
        self.flow = np.asarray(flow_um_s, dtype=float)
        self.rig = rig
        self.velocity_unit = velocity_unit
        self.f_max_hz = f_max_hz

    def disturbance(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = np.asarray(u, dtype=float)
        angle = 2 * np.arctan2(u[:, 1], u[:, 0]) + self.phase_rad
        bias = (
            self.bias * np.hypot(u[:, 0], u[:, 1])[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
        )
        return bias + self.flow, np.full(u.shape, 0.1)

    def velocity(self, u: np.ndarray) -> np.ndarray:
        return self.gain_matrix @ u + self.disturbance(np.asarray(u, dtype=float)[None])[0][0]


def _rotation(angle_rad: float) -> np.ndarray:
    return np.array([[np.cos(angle_rad), -np.sin(angle_rad)], [np.sin(angle_rad), np.cos(angle_rad)]])


# sim/scenarios/strong_flow.toml's physics at 3 Hz: a0 = 5.2 um/cycle, axis gains 1.1 / 0.9, motion
# 95 degrees from the command, bias 2.8 um/cycle at phase 2 rad, flow (-6, 3.5) um/s.
STRONG_FLOW_LIKE = dict(
    gain_matrix=5.2 * np.diag([1.1, 0.9]) @ _rotation(np.radians(95.0)),
    bias_um_per_cycle=2.8,
    phase_rad=2.0,
    flow_um_s=(-6.0, 3.5),
)


class SteppingOutModel:
    """Rolls as gain_matrix u up to `stepout_hz`; above it the bot slips and rolls as if at
    stepout_hz - fall (f - stepout_hz), as near a rig's step-out. Linearised at a fast command toward
    something, turning away looks slower than it is, so a linearised QP can find no way out where one exists."""

    def __init__(self, gain_matrix, stepout_hz, fall, *, rig="testrig", velocity_unit="um/s", f_max_hz=5.0):
        self.gain_matrix = np.asarray(gain_matrix, dtype=float)
        self.stepout_hz, self.fall = stepout_hz, fall
        self.rig, self.velocity_unit, self.f_max_hz = rig, velocity_unit, f_max_hz

    def disturbance(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = np.asarray(u, dtype=float)
        f = np.hypot(u[:, 0], u[:, 1])
        slipping = np.clip(self.stepout_hz - self.fall * (f - self.stepout_hz), 0, None) / np.maximum(f, 1e-9)
        factor = np.where(f <= self.stepout_hz, 1.0, slipping)
        return (u @ self.gain_matrix.T) * (factor[:, None] - 1), np.full(u.shape, 0.1)

    def velocity(self, u: np.ndarray) -> np.ndarray:
        return self.gain_matrix @ u + self.disturbance(np.asarray(u, dtype=float)[None])[0][0]


class SlippingHeadingBiasModel(HeadingBiasModel):
    """HeadingBiasModel whose rolling (gain and bias, not the flow) falls above `stepout_hz` as the magnet
    slips, to stepout_hz - fall (f - stepout_hz) cycles per second: the simulator's step-out below
    f_max, where a coil's L/R lowers the field at high frequency."""

    def __init__(self, stepout_hz, fall, **heading_bias):
        super().__init__(**heading_bias)
        self.stepout_hz, self.fall = stepout_hz, fall

    def disturbance(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = np.asarray(u, dtype=float)
        f = np.hypot(u[:, 0], u[:, 1])
        slipping = np.clip(self.stepout_hz - self.fall * (f - self.stepout_hz), 0, None) / np.maximum(f, 1e-9)
        factor = np.where(f <= self.stepout_hz, 1.0, slipping)
        bias, std = super().disturbance(u)
        rolling = u @ self.gain_matrix.T + bias - self.flow
        return rolling * factor[:, None] - u @ self.gain_matrix.T + self.flow, std
