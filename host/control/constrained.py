"""The tracking MPC kept inside a workspace and out of keep-out zones, with chance constraints.

The same controller and modes (none, gp_constant, gp_along_horizon, gp_tabulated) as MpcController,
with the tracking QP's positions also held to the half-planes of constraints.py at every stage. The
half-planes are built once per step, linearised along the path the model itself predicts for the plan
sent at the last step (one stage on; a QP's linearised path can run through a zone, and the tangent
facing such a point shuts out the side the cellbot is on), and tightened by the position std along the
horizon, so every QP of a step (the re-linearising modes solve several) answers to the same constraints.

The std of a period's step is the larger of the model's (its velocity std at the planned control) and
the one this run shows: the exponential mean, over about `RESIDUAL_PERIODS` periods, of the squared
miss between each measured period's displacement and the model's for the command that moved the bot.
In closed loop the model can miss by far more than it says (a wrong lag makes the commands chatter, a
command near step-out is not what circular training saw): on the obstacle campaign the measured miss
was up to 6x the model's std where the cellbot touched a cell. The commands already sent (dead time)
add their periods' variance too: the plan starts where they take the bot, which is not known better.

When no plan meets the constraints at the step's linearisations, a constant plan that the model itself
says keeps them (the cheapest of `RESCUE_HEADINGS` headings x `RESCUE_FRACTIONS` of the frequency
limit) is linearised at, which makes that QP feasible; a linearisation at a plan near the frequency
limit can say no plan exists where one does. Every plan sent keeps the step's half-planes along its
path under the model itself, not only under the QP's linearisation of it.

When no plan holds the zones with the stated probability, the step holds them with
`RELAXED_PROBABILITIES` in turn (75 %, then untightened) and says so (a warning, and the step's status).
Only when not even the untightened zones can be kept does the controller turn the field off and say
so. Turning it off at once, as this module first did, let a flow carry the cellbot into the very cell
the constraint was about (obstacle campaign, docs/campaign.md).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import replace
from statistics import NormalDist

import numpy as np
import piqp

from .config import MpcConfig
from .constraints import Workspace
from .controller import ActuationModel, MpcController, StepResult
from .frequency_disk import FrequencyDisk
from .tracking_qp import CondensedTrackingQP, QpSolution

log = logging.getLogger(__name__)

RESIDUAL_PERIODS = 30.0  # the run's measured miss is averaged over about this many periods
# when no plan holds the zones with the stated probability: these, in turn
RELAXED_PROBABILITIES = (0.75, 0.5)
RESCUE_HEADINGS = 16
RESCUE_FRACTIONS = (0.25, 0.5, 0.75, 1.0)  # of the frequency disk's face distance


class ConstrainedTrackingQP(CondensedTrackingQP):
    """The condensed tracking QP plus per-stage half-planes on the positions (a new dense PIQP problem per
    step: the rows change with the linearisation)."""

    def __init__(
        self,
        gains: np.ndarray,
        dt_s: float,
        q: np.ndarray,
        r: np.ndarray,
        gamma: float,
        disk: FrequencyDisk,
        workspace: Workspace,
        step_std_of: Callable[[np.ndarray], np.ndarray],
    ):
        super().__init__(gains, dt_s, q, r, gamma, disk)
        self.workspace = workspace
        self._step_std_of = step_std_of  # position std (N,) of one period's step at controls (N, 2), um
        self._sent: QpSolution | None = None
        self._dead_variance = 0.0
        # this step's half-planes (stage, normal, bound), built at its first QP
        self.rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.p0_um = np.zeros(2)  # where this step's plans start
        self.sigma_um = np.zeros(len(gains))  # this step's position std per stage
        self.probability = workspace.probability  # this step's: the workspace's, or less when relaxed

    def begin_step(
        self, sent: QpSolution | None, dead_variance_um2: float, probability: float | None = None
    ) -> None:
        """A new period: linearise along `sent` (the plan sent at the last step, None: at the current position),
        add the variance of the dead-time periods before the plan starts, and hold the zones with `probability`
        (None: the workspace's)."""
        self._sent, self._dead_variance, self.rows = sent, dead_variance_um2, None
        self.probability = self.workspace.probability if probability is None else probability

    def _rows_at(self, p0_um: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self.horizon
        if self._sent is not None:
            predicted = np.vstack([self._sent.path_um[1:], self._sent.path_um[-1:]])
            planned = np.vstack([self._sent.controls[1:], self._sent.controls[-1:]])
        else:
            predicted, planned = np.repeat(np.asarray(p0_um, float)[None], n, axis=0), np.zeros((n, 2))
        step_std = np.asarray(self._step_std_of(planned), dtype=float)
        self.sigma_um = np.sqrt(self._dead_variance + np.cumsum(step_std**2))
        relaxed = self.probability < self.workspace.probability  # then the workspace's z > 0
        z_ratio = NormalDist().inv_cdf(self.probability) / self.workspace.z if relaxed else 1.0  # 50 %: 0
        return self.workspace.half_planes(predicted, z_ratio * self.sigma_um)

    def solve(self, p0_um: np.ndarray, offsets_um: np.ndarray, refs_um: np.ndarray) -> QpSolution:
        n = self.horizon
        if self.rows is None:  # once per step, at its first QP (p0 is where the dead time leaves the bot)
            self.rows, self.p0_um = self._rows_at(p0_um), np.array(p0_um, dtype=float)
        stages, normals, bounds = self.rows
        c = self.linear_term(p0_um, offsets_um, refs_um)
        base = self.predicted_path(p0_um, offsets_um, np.zeros(2 * n))  # positions with U = 0
        path_from_controls = self._path_term[:, -2 * n :].reshape(n, 2, 2 * n)  # stage, axis, control
        rows = np.einsum("ri,rik->rk", normals, path_from_controls[stages])
        upper = bounds - np.einsum("ij,ij->i", normals, base[stages])
        faces = self.face_rows
        g = rows if faces is None else np.vstack([faces, rows])
        limit = self.disk.face_distance_hz
        lower = np.concatenate(
            [np.full(0 if faces is None else len(faces), -limit), np.full(len(rows), -np.inf)]
        )
        upper = np.concatenate([np.full(0 if faces is None else len(faces), limit), upper])
        bound = np.full(2 * n, limit)
        solver = piqp.DenseSolver()
        solver.setup(
            np.asfortranarray(self.hessian),
            c,
            None,
            None,
            np.asfortranarray(g) if len(g) else None,
            lower if len(g) else None,
            upper if len(g) else None,
            -bound,
            bound,
        )
        status = solver.solve()
        controls = np.array(solver.result.x)
        solved = status == piqp.PIQP_SOLVED
        name = (
            status.name
            if solved or status != piqp.PIQP_PRIMAL_INFEASIBLE
            else (
                f"infeasible: no plan keeps the cellbot inside the workspace and out of the keep-out zones with "
                f"{100 * self.probability:g} % probability"
            )
        )
        return QpSolution(
            controls.reshape(-1, 2), self._path(controls), solved, name, solver.result.info.iter
        )


class ConstrainedController(MpcController):
    """MpcController whose plans respect `workspace` (walls, keep-out zones) with its stated probability."""

    def __init__(self, config: MpcConfig, model: ActuationModel, workspace: Workspace):
        self.workspace = workspace
        super().__init__(config, model)

    def _install(self, model: ActuationModel) -> None:
        super()._install(model)
        gains = np.repeat(self._gain[None], self.config.horizon, axis=0)
        cfg = self.config
        self._constrained = ConstrainedTrackingQP(
            gains, cfg.dt_s, cfg.q, cfg.r, cfg.gamma, self.disk, self.workspace, self._step_std
        )
        self._qp = self._constrained
        headings = 2 * np.pi * np.arange(RESCUE_HEADINGS) / RESCUE_HEADINGS
        unit = np.column_stack([np.cos(headings), np.sin(headings)])
        levels = self.disk.face_distance_hz * np.array(RESCUE_FRACTIONS)
        self._rescue_plans = np.repeat(
            (levels[:, None, None] * unit[None]).reshape(-1, 1, 2), cfg.horizon, axis=1
        )
        self._relaxed_probabilities = [p for p in RELAXED_PROBABILITIES if p < self.workspace.probability]
        self.held_probability = self.workspace.probability  # the last step's plan held the zones with this
        self.relaxed_steps = 0
        self._miss_um2 = np.zeros(2)  # the run's mean squared miss per period, per axis (0: none seen yet)
        self._measured: tuple[np.ndarray, np.ndarray] | None = None  # last position and the command moving it

    def reset(self) -> None:
        super().reset()
        self._sent_plan: QpSolution | None = None
        self._measured = None

    @property
    def measured_step_std_um(self) -> float:
        """The run's measured one-period miss (larger axis), um; 0 before the second measured step."""
        return float(np.sqrt(self._miss_um2.max()))

    def _step_std(self, controls: np.ndarray) -> np.ndarray:
        """Position std (N,) of one period's step at controls (N, 2): the model's or the run's, the larger."""
        model_std = self.config.dt_s * np.asarray(self.model.disturbance(controls)[1], dtype=float).max(
            axis=1
        )
        return np.maximum(model_std, self.measured_step_std_um)

    def _step(self, position_um, reference_um) -> StepResult:
        p0 = np.asarray(position_um, dtype=float)
        self._learn_miss(p0)
        d = self.dead_time_periods
        dead_variance = float(self.pending_shares @ self._step_std(self._pending) ** 2) if d else 0.0
        self._constrained.begin_step(self._sent_plan, dead_variance)
        before = self._pending.copy(), self._applied.copy(), self._plan
        result = super()._step(position_um, reference_um)
        held_before, self.held_probability = self.held_probability, self.workspace.probability
        for probability in self._relaxed_probabilities:
            if result.ok or self._constrained.rows is None:  # solved, or failed before any QP
                break
            self._pending, self._applied, self._plan = before[0].copy(), before[1].copy(), before[2]
            self._constrained.begin_step(self._sent_plan, dead_variance, probability)
            relaxed = super()._step(position_um, reference_um)
            if relaxed.ok:
                self.held_probability, self.relaxed_steps = probability, self.relaxed_steps + 1
                result = replace(
                    relaxed,
                    status=f"{relaxed.status}: keep-out zones held with {100 * probability:g} % probability, "
                    f"not {100 * self.workspace.probability:g} %",
                )
        if not result.ok and self._relaxed_probabilities and self._constrained.rows is not None:
            result = replace(result, reason=f"{result.reason}; nor with less, down to the zones untightened")
        if result.ok and self.held_probability < min(held_before, self.workspace.probability):
            log.warning("%s: no plan held them with more", result.status)
        # the next step linearises along the sent plan's path under the model itself (module docstring)
        plan, self._sent_plan = result.planned_controls, None
        if result.ok and plan is not None and self._constrained.rows is not None:
            kept = self._kept(self._constrained.p0_um, plan[None])
            if kept is not None:
                self._sent_plan = QpSolution(plan, kept[1][0], True, result.status, 0)
        if p0.shape == (2,) and np.all(np.isfinite(p0)):
            self._measured = p0, self._coming_command(before[0])
        else:
            self._measured = None
        return result

    def coast(self) -> StepResult:
        result = super().coast()
        sent = self._sent_plan
        if result.ok and sent is not None:  # the next step's half-planes lie one stage further on
            self._sent_plan = sent._replace(
                controls=np.vstack([sent.controls[1:], sent.controls[-1:]]),
                path_um=np.vstack([sent.path_um[1:], sent.path_um[-1:]]),
            )
        else:
            self._sent_plan = None
        self._measured = None  # no position this period: the next one's miss is not one period's
        return result

    def _coming_command(self, pending: np.ndarray) -> np.ndarray:
        """The command that moves the bot over the coming period, given the commands pending before this
        step: the oldest for its share of the period and the next (or the one sent now) for the rest, taken
        as their weighted mean; with no dead time, the one sent now."""
        if not self.dead_time_periods:
            return self._applied.copy()
        share = self.pending_shares[0]
        following = pending[1] if len(pending) > 1 else self._applied
        return share * pending[0] + (1 - share) * following

    def _learn_miss(self, p0: np.ndarray) -> None:
        """Fold the last period's miss (measured step less the model's for the command that moved the bot)
        into the run's mean."""
        if self._measured is None or p0.shape != (2,) or not np.all(np.isfinite(p0)):
            return
        last, moving = self._measured
        mean = self._disturbance_mean(moving[None])
        if mean is None:
            return
        miss = p0 - last - self.config.dt_s * (self._gain @ moving + mean[0])
        if not np.all(np.isfinite(miss)):
            return
        if not self._miss_um2.any():
            self._miss_um2 = miss**2
        else:
            self._miss_um2 = self._miss_um2 + (miss**2 - self._miss_um2) / RESIDUAL_PERIODS

    def _rescue_plan(self, p0: np.ndarray, refs: np.ndarray) -> tuple[QpSolution, np.ndarray] | None:
        """The cheapest constant plan whose path under the model itself keeps this step's tightened
        half-planes, with its disturbance, or None. The QP linearised at it has it as a feasible point."""
        plans = self._rescue_plans
        kept = self._kept(p0, plans)
        if kept is None or not kept[0].any():
            return None
        keeps, paths, mean = kept
        costs = self._model_costs(p0, refs, plans[keeps])
        if costs is None:
            return None
        best = np.flatnonzero(keeps)[int(np.argmin(costs))]
        return QpSolution(plans[best], paths[best], True, "solved (rescue plan)", 0), mean[best]

    def _keeps_constraints(self, p0: np.ndarray, controls: np.ndarray) -> bool:
        kept = self._kept(p0, controls[None])
        return kept is not None and bool(kept[0][0])

    def _kept(self, p0: np.ndarray, plans: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Which of plans (m, N, 2) keep this step's half-planes along their paths under the model itself,
        the paths (m, N, 2) and the disturbance (m, N, 2); None if the model is not finite there."""
        predicted = self._model_paths(p0, plans)
        if predicted is None:
            return None
        paths, mean = predicted
        rows = self._constrained.rows
        if rows is None:  # no QP this step yet: nothing to keep
            return np.ones(len(plans), dtype=bool), paths, mean
        stages, normals, bounds = rows
        keeps = np.all(np.einsum("ri,mri->mr", normals, paths[:, stages]) <= bounds + 1e-6, axis=1)
        return keeps, paths, mean
