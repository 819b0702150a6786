"""The lockstep integrator: held coil duties in, cellbot stage position out, deterministic under a seed."""

from __future__ import annotations

import math

import numpy as np

from cellbot.sim.physics.coil_field import CoilField
from cellbot.sim.physics.motion import RollingMotion
from cellbot.sim.physics.rotation import rolling_heading_and_rate, rotation_per_substep
from cellbot.sim.scenario import Scenario

PHYSICS_STREAM = 0  # random stream of the physics under the scenario seed (the camera uses another)
CONTACT_RELEASE_UM = (
    0.5  # a new contact is counted only after the cellbot was this far clear of every obstacle
)


class CellbotPhysics:
    """One cellbot driven by six coils.

    `advance(t_end_s, t_s, duties)` takes duty samples (k,) times and (k, 6) signed
    duties (coils +X -X +Y -Y +Z -Z), each held until the next sample, and
    integrates from `time_s` to `t_end_s` in sub-steps. Samples later than
    `t_end_s` are kept for the next call. Actuation latency delays the rolling
    state (heading, rate, |B|) by `latency_s`, resolved to sub-steps.

    `position_um` (2,) is in the stage frame (x right, y up); `true_velocity_um_s`
    is the deterministic velocity of the last sub-step (Brownian motion has none).
    The random draws are one stream, so chunking a run at sub-step boundaries does not change it.

    The scenario's obstacles are solid: the cellbot's outline (the carrying cell, of the camera's
    cell diameter, around the robot less its offset) does not enter one; the motion into it is
    removed, so the cellbot stops there or slides along it. `contacts` counts the times it touched
    one after having been CONTACT_RELEASE_UM clear of all.
    """

    def __init__(self, scenario: Scenario, seed: int | None = None):
        self.scenario = scenario
        p = scenario.physics
        self.params = p
        self.motion = RollingMotion(p)
        self._field = CoilField(scenario.rig.coil_wiring, scenario.rig.coil_time_constant_s)
        self._rng = np.random.default_rng([scenario.seed if seed is None else seed, PHYSICS_STREAM])
        self._samples_per_substep = max(1, round(p.substep_s / p.field_sample_s))
        self._grids: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.time_s = 0.0
        self.position_um = np.array([p.start_x_um, p.start_y_um], dtype=float)
        self.true_velocity_um_s = np.zeros(2)
        # rolling state per past sub-step, kept for the latency: end time, heading, rate, |B|
        self._history = np.zeros((1, 4))
        o, c = scenario.obstacles, scenario.camera
        self._obstacle_centers = np.column_stack([o.x_um, o.y_um]).reshape(-1, 2)
        self._obstacle_reach = np.asarray(o.radius_um, dtype=float) + c.cell_diameter_um / 2
        self._cell_offset = np.array([c.robot_offset_x_um, c.robot_offset_y_um])
        self.contacts = 0
        self._in_contact = False

    def advance(self, t_end_s: float, t_s=(), duties=None) -> None:
        if duties is None:
            duties = np.empty((0, 6))
        self._field.push(t_s, duties)
        span = t_end_s - self.time_s
        if not span >= 0:
            raise ValueError(
                f"advance to {t_end_s} s is before the physics time {self.time_s} s; time only moves forward"
            )
        if span == 0:
            return
        p = self.params
        count = max(1, math.ceil(span / p.field_sample_s - 1e-6))  # not one extra for a rounding excess
        step_s = span / count
        samples, last_of_substep = self._grid(count)
        grid_t = self.time_s + step_s * samples
        previous = self._field.field
        field = self._field.sample(grid_t, step_s)
        rotation, magnitude = rotation_per_substep(previous, field, self._samples_per_substep)
        ends = np.take(grid_t, last_of_substep)
        durations = np.diff(ends, prepend=self.time_s)
        heading, rate = rolling_heading_and_rate(rotation / durations[:, None], p.chirality)
        state = self._delayed(np.column_stack([ends, heading, rate, magnitude]))
        velocity = self.motion.velocity(state[:, 1], state[:, 2], state[:, 3])
        step = velocity * durations[:, None]
        if p.diffusion_um2_s > 0:
            step += (
                self._rng.standard_normal(step.shape) * np.sqrt(2.0 * p.diffusion_um2_s * durations)[:, None]
            )
        self.position_um = self._moved(step)
        self.true_velocity_um_s = velocity[-1]
        self.time_s = float(t_end_s)

    def _grid(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Sample numbers 1..count of an advance and the index of each sub-step's last sample (kept: the
        periods of a run mostly have the same count)."""
        if count not in self._grids:
            substeps = -(-count // self._samples_per_substep)
            last = np.minimum(np.arange(1, substeps + 1) * self._samples_per_substep, count) - 1
            self._grids[count] = np.arange(1, count + 1, dtype=float), last
        return self._grids[count]

    def _moved(self, steps: np.ndarray) -> np.ndarray:
        """The position after the sub-steps' displacements (k, 2), with the obstacles solid."""
        if not len(self._obstacle_reach):
            return self.position_um + steps.sum(axis=0)
        cell = self.position_um - self._cell_offset
        clearance = self._clearance(cell + np.cumsum(steps, axis=0)).min(axis=1)
        if clearance.min() > 0:
            self._in_contact &= not (clearance > CONTACT_RELEASE_UM).any()
            return self.position_um + steps.sum(axis=0)
        for step in steps:
            cell = self._solid_step(cell, step)
        return cell + self._cell_offset

    def _solid_step(self, cell: np.ndarray, step: np.ndarray) -> np.ndarray:
        """One sub-step of the outline's centre: the component into an obstacle it would enter is removed."""
        new = cell + step
        clearance = self._clearance(new[None])[0]
        if clearance.min() > 0:
            self._in_contact &= clearance.min() <= CONTACT_RELEASE_UM
            return new
        for i in np.flatnonzero(clearance <= 0):
            outward = cell - self._obstacle_centers[i]
            outward /= np.hypot(*outward)
            step = step - min(0.0, float(step @ outward)) * outward
        new = cell + step
        for i in np.flatnonzero(self._clearance(new[None])[0] < 0):  # on the boundary, not a hair inside
            away = new - self._obstacle_centers[i]
            new = self._obstacle_centers[i] + away * (self._obstacle_reach[i] / np.hypot(*away))
        if not self._in_contact:
            self.contacts += 1
        self._in_contact = True
        return new

    def _clearance(self, cells: np.ndarray) -> np.ndarray:
        """Gap (n, m) between the outline at centres (n, 2) and each obstacle's edge (um)."""
        offset = cells[:, None, :] - self._obstacle_centers[None]
        return np.hypot(offset[..., 0], offset[..., 1]) - self._obstacle_reach[None]

    def _delayed(self, new_state: np.ndarray) -> np.ndarray:
        """The rolling state in force `latency_s` before each new sub-step's end."""
        latency = self.params.latency_s
        history = np.concatenate([self._history, new_state])
        if latency == 0:
            self._history = new_state[-1:]
            return new_state
        lookup = np.searchsorted(history[:, 0], new_state[:, 0] - latency - 1e-12, side="left")
        lookup = np.clip(lookup, 0, len(history) - 1)
        keep_from = max(0, np.searchsorted(history[:, 0], new_state[-1, 0] - latency, side="left") - 1)
        self._history = history[keep_from:]
        return np.take(history, lookup, axis=0)
