"""The cellbot's deterministic velocity for a rolling state: the paper's model plus learnable disturbances.

p_dot = a0 f_roll g(f_roll) K M dir(h) + f_roll b [cos(n h + phase), sin(n h + phase)] + flow

h is the coil-frame rolling heading, M the coil-to-stage misalignment (rotation
after an optional mirror), K = diag(gain_x, gain_y). f_roll is the bot's mean
rotation rate: the field's rate below step-out, f - sqrt(f^2 - f_cut^2) above
it (a magnet that slips behind its field), 0 below the adhesion frequency.
The heading bias and the frequency gain are smooth in (h, f), so a GP on
(heading, f) can learn them; Brownian motion (added by the integrator) cannot.
"""

from __future__ import annotations

import numpy as np

from cellbot.sim.physics.coil_field import settled_magnitude
from cellbot.sim.scenario import PhysicsParams


class RollingMotion:
    """Stage-frame velocity (um/s) from field rotation rate, coil-frame heading and field magnitude."""

    def __init__(self, params: PhysicsParams):
        self.params = params
        rot = params.coil_to_stage_rotation_rad
        rotation = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
        self.coil_to_stage = rotation @ np.diag([1.0, float(params.coil_to_stage_handedness)])
        self.axis_gain = np.array([params.gain_x, params.gain_y])
        self.flow_um_s = np.array([params.flow_x_um_s, params.flow_y_um_s])
        self._direction_to_stage = self.coil_to_stage.T * self.axis_gain  # row vectors: d @ (M^T K)

    def rolling_rate_hz(self, frequency_hz, field_magnitude):
        """Mean rotation rate of the bot: step-out above the (field-proportional) cut-off, adhesion below."""
        p = self.params
        f = np.asarray(frequency_hz, dtype=float)
        cutoff = p.stepout_hz_at_full_field * np.asarray(field_magnitude, dtype=float)
        excess = np.sqrt(np.maximum(f * f - cutoff * cutoff, 0.0))
        # above the cut-off the rate is f - excess, written without the cancellation; below, f itself
        rate = np.where(f <= cutoff, f, cutoff * cutoff / np.maximum(f + excess, 1e-300))
        return np.where(f < p.adhesion_below_hz, 0.0, rate)

    def velocity(self, heading_rad, frequency_hz, field_magnitude) -> np.ndarray:
        """Velocity (n, 2) um/s, without Brownian motion."""
        p = self.params
        heading = np.asarray(heading_rad, dtype=float)
        rate = self.rolling_rate_hz(frequency_hz, field_magnitude)
        speed = (
            p.rolling_um_per_cycle
            * rate
            * np.maximum(0.0, 1.0 + p.gain_slope_per_hz * (rate - p.gain_reference_hz))
        )
        bias_angle = p.heading_bias_harmonic * heading + p.heading_bias_phase_rad
        bias = p.heading_bias_um_per_cycle * rate
        velocity = np.empty((*heading.shape, 2))
        velocity[..., 0] = speed * np.cos(heading)
        velocity[..., 1] = speed * np.sin(heading)
        velocity = velocity @ self._direction_to_stage
        velocity[..., 0] += bias * np.cos(bias_angle) + self.flow_um_s[0]
        velocity[..., 1] += bias * np.sin(bias_angle) + self.flow_um_s[1]
        return velocity

    def commanded_velocity(
        self,
        heading_rad,
        frequency_hz,
        amplitude=1.0,
        field_chirality: int = 1,
        coil_time_constant_s: float = 0.0,
    ):
        """Ground-truth steady velocity for a rolling-field command (coil-frame heading), e.g. to score a learner.

        A field of chirality c rotates so that a bot of chirality +1 rolls along c * d. Coils with a time
        constant (the scenario's rig.coil_time_constant_s) make the settled field smaller at higher
        frequencies, and the step-out earlier.
        """
        heading = np.asarray(heading_rad, dtype=float)
        if field_chirality * self.params.chirality < 0:
            heading = heading + np.pi
        magnitude = settled_magnitude(frequency_hz, amplitude, coil_time_constant_s)
        return self.velocity(
            heading, frequency_hz, np.broadcast_to(magnitude, np.broadcast(heading, magnitude).shape)
        )
