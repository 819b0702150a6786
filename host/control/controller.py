"""The MPC controller: one step = disturbance estimate + tracking QP + first control.

The control loop calls `step` once per period with the measured position and the
reference samples r_1..r_N. `step` never raises: a non-finite input, a malformed
reference, a refused model or a solver failure returns the field-off command with
the reason in the result (and logs it once when it first appears). Invalid settings
and an unusable model raise ValueError at construction instead, outside the loop.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, cast

import numpy as np

from .command import FieldCommand
from .config import MpcConfig
from .disturbance_table import DisturbanceTable
from .feasibility import step_out_hz
from .frequency_disk import FrequencyDisk
from .frequency_limit import frequency_limit
from .tracking_qp import CondensedTrackingQP, QpSolution, SparseTrackingQP, stage_weights

log = logging.getLogger(__name__)

# Sequential mode stops re-linearising once the plan moves less than this.
SEQUENTIAL_TOLERANCE_HZ = 1e-6
# gp_tabulated refines every start plan when a plan's first command is at this share of the limit or more
# and the model's speed falls before the limit (feasibility.step_out_hz)
SATURATED = 0.98
# how far behind (in the reference's travel over the horizon) a plan at the limit has every start refined: at
# 1 the bench's step with the lab model (at the limit 93 % of the time, 1.39 travels behind at the median)
# took 3.4-3.6 ms, at 2 0.6-0.7 ms; a drawn scenario's runaway (tests/workflow/test_tabulated_campaign_case):
# 1.5-1.9 um mean error at six seeds with it at 2, 1.9-10.5 um without
BEHIND = 2.0
# in that state, constant plans at this many frequencies up to the limit (and at the model's step-out) times
# this many headings are costed under the model, the cheapest a candidate and a start (`_cheapest_constant_plan`)
CONSTANT_FREQUENCIES = 8
CONSTANT_HEADINGS = 16


class ActuationModel(Protocol):
    """What the controller needs of a learned model (cellbot.learning.model.CellbotModel).

    Stage velocity = gain_matrix @ u + disturbance(u), u = f [cos heading, sin heading].
    """

    @property
    def gain_matrix(self) -> np.ndarray: ...

    velocity_unit: str
    f_max_hz: float

    @property
    def rig(self) -> str: ...

    def disturbance(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and std of the disturbance velocity at controls u (n, 2), each (n, 2).

        A model may also offer `disturbance_mean(u)`, the mean alone; the controller, which
        needs only the mean, then calls that (a GP's std costs far more than its mean)."""


@dataclass
class StepResult:
    """One step's command and diagnostics; `reason` says why the field is off, else None."""

    command: FieldCommand
    reason: str | None
    status: str
    planned_controls: np.ndarray | None = None
    predicted_path_um: np.ndarray | None = None
    disturbance_velocity: np.ndarray | None = None
    qp_solves: int = 0
    qp_iterations: int = 0
    solve_time_s: float = 0.0

    @property
    def ok(self) -> bool:
        return self.reason is None


def model_problem(model: Any, config: MpcConfig) -> str | None:
    """Why `model` cannot drive this controller, or None if it can."""
    try:
        rig, unit = model.rig, model.velocity_unit
        gain = np.asarray(model.gain_matrix, dtype=float)
        f_max = float(model.f_max_hz)
        callable_disturbance = callable(model.disturbance)
    except (AttributeError, TypeError, ValueError) as exc:
        return f"model lacks the controller's interface ({exc}); give a cellbot.learning model"
    if rig != config.rig:
        return f"model was learned on rig {rig!r}, this controller drives rig {config.rig!r}; learn a model on this rig"
    if unit != config.velocity_unit:
        return f"model velocities are in {unit!r}, the controller needs {config.velocity_unit!r}; relearn or convert the model"
    if gain.shape != (2, 2) or not np.all(np.isfinite(gain)):
        return f"model gain_matrix must be a finite 2x2 matrix, got {gain.tolist()}"
    if not np.isfinite(f_max) or f_max <= 0:
        return f"model f_max_hz = {f_max} must be a positive frequency"
    if not callable_disturbance:
        return "model.disturbance is not callable"
    return None


class MpcController:
    """Receding-horizon tracking with the learned actuation model (see MpcConfig for the problem)."""

    def __init__(self, config: MpcConfig, model: ActuationModel):
        self.config = config
        problem = model_problem(model, config)
        if problem:
            raise ValueError(problem)
        self._install(model)

    def _install(self, model: ActuationModel) -> None:
        cfg = self.config
        self.model = model
        self._mean_of = getattr(model, "disturbance_mean", None)
        self.f_max_hz = frequency_limit(cfg.f_max_hz, model_hz=model.f_max_hz).hz
        self.disk = FrequencyDisk(self.f_max_hz, cfg.disk_sides)
        self._table: DisturbanceTable | None = None  # gp_tabulated: built at the first step
        self.step_out_hz: float | None = None  # gp_tabulated: the model's step-out, found from the table
        self._constant_plans: np.ndarray | None = None  # gp_tabulated: searched at the limit
        self._gain = np.asarray(model.gain_matrix, dtype=float)
        gains = np.repeat(self._gain[None], cfg.horizon, axis=0)
        qp_class = CondensedTrackingQP if cfg.formulation == "condensed" else SparseTrackingQP
        self._qp = qp_class(gains, cfg.dt_s, cfg.q, cfg.r, cfg.gamma, self.disk)
        self._weights = stage_weights(cfg.q, cfg.gamma, cfg.horizon)
        headings = 2 * np.pi * np.arange(cfg.linearisation_starts) / max(1, cfg.linearisation_starts)
        starts = self.disk.face_distance_hz * np.column_stack([np.cos(headings), np.sin(headings)])
        self._start_plans = np.repeat(starts[:, None, :], cfg.horizon, axis=1)
        # the lag in periods, fraction and all (a lag of 1.4 periods moves the bot 60 % of the coming period
        # by the command one back and 40 % by the one before), to a millionth (the lag is found on a grid of
        # quarter periods; its float can fall a hair off)
        lead = (
            min(max(0.0, round(float(getattr(model, "lag_s", 0.0)) / cfg.dt_s, 6)), cfg.horizon - 1)
            if cfg.dead_time_periods is None
            else float(cfg.dead_time_periods)
        )
        self.lead_periods = lead
        self.dead_time_periods = math.ceil(lead)  # commands sent that have not yet moved the bot in full
        # the share of the period each moves the bot for until the command sent now does: the oldest for the
        # rest of the coming period, the others in full; then the reference lead + 1..N periods on (r_k is
        # k periods on; the last step extrapolated past r_N)
        self.pending_shares = np.ones(self.dead_time_periods)
        self.pending_shares[:1] = 1.0 - (self.dead_time_periods - lead)
        at = lead + np.arange(1, cfg.horizon + 1)
        # into r_1..r_{N+d}: the sample at or before each, the next one, and the share between them
        index = np.floor(at).astype(int) - 1
        following = np.minimum(index + 1, cfg.horizon + self.dead_time_periods - 1)
        self._reference_index = index, following, (at - np.floor(at))[:, None]
        self._refused: str | None = None
        self.reset()

    def _tabulate(self) -> None:
        """gp_tabulated: sample the model's mean once; later model calls in this mode read the table.
        A model that changes in place (online learning) says so by raising its `revision`. A model
        that fails here fails the step (field off with the reason), as it would in the other modes."""
        self._table = None  # until it is built: a model that fails is asked again at the next step
        self._mean_of = getattr(self.model, "disturbance_mean", None)  # the model's own, to sample
        revision = getattr(self.model, "revision", 0)
        self._table = DisturbanceTable(self._grid_mean, self.f_max_hz)
        self._table_revision, self._mean_of = revision, self._table.mean
        table = self._table
        self.step_out_hz = step_out_hz(lambda u: u @ self._gain.T + table.mean(u), self.f_max_hz)
        face = self.disk.face_distance_hz
        frequencies = face * np.arange(1, CONSTANT_FREQUENCIES + 1) / CONSTANT_FREQUENCIES
        if self.step_out_hz is not None and self.step_out_hz < face:
            frequencies = np.append(frequencies, self.step_out_hz)
        headings = 2 * np.pi * np.arange(CONSTANT_HEADINGS) / CONSTANT_HEADINGS
        controls = (frequencies[:, None, None] * np.stack([np.cos(headings), np.sin(headings)], -1)).reshape(
            -1, 2
        )
        self._constant_plans = np.repeat(controls[:, None, :], self.config.horizon, axis=1)

    def _refresh_table(self) -> None:
        """The table, built at the first step and again whenever the model's `revision` moved on."""
        if self._table is None or getattr(self.model, "revision", 0) != self._table_revision:
            self._tabulate()

    def _grid_mean(self, u: np.ndarray) -> np.ndarray:
        mean = self._disturbance_mean(u)
        if mean is None:
            raise ValueError("model disturbance is not finite on the frequency grid")
        return mean

    def set_model(self, model: ActuationModel) -> str | None:
        """Swap in a newly learned model. Returns None, or the reason it was refused; a refused
        model leaves the controller commanding field off until a valid model arrives."""
        problem = model_problem(model, self.config)
        if problem:
            self._refused = f"model refused: {problem}"
            log.warning(self._refused)
            return problem
        self._install(model)
        return None

    def reset(self) -> None:
        """Forget the applied command and the last plan (e.g. after the field was off)."""
        self._applied = np.zeros(2)
        self._pending = np.zeros((self.dead_time_periods, 2))  # sent, not yet moving the bot (oldest first)
        self._plan: np.ndarray | None = None
        self._coasted = 0  # periods in a row sent from the last plan without a position (`coast`)
        self._last_reason: str | None = None

    def step(self, position_um: np.ndarray, reference_um: np.ndarray) -> StepResult:
        """The command for now, given the position p_0 (2,) and the reference r_1..r_N (N, 2) in um."""
        start = time.perf_counter()
        try:
            result = self._step(position_um, reference_um)
        except Exception as exc:  # the loop must get a command, whatever broke
            result = self._field_off(f"internal error in the controller: {exc!r}")
        result.solve_time_s = time.perf_counter() - start
        return self._reported(result)

    def coast(self) -> StepResult:
        """A period without a position (a dropped frame): the next command of the plan sent last, which
        the step before planned for this period, for at most horizon - 1 periods in a row; then, or
        with no plan, field off."""
        if self._plan is None or self._coasted >= self.config.horizon - 1:
            result = self._field_off("no position (lost track?) and no plan left to follow")
        else:
            u = self.disk.clip(self._plan[1])
            self._sent(u)
            self._plan, self._coasted = np.vstack([self._plan[1:], self._plan[-1:]]), self._coasted + 1
            result = StepResult(
                FieldCommand.from_control(u, self.config.amplitude),
                None,
                "coasting on the last plan",
                self._plan,
            )
        return self._reported(result)

    def _reported(self, result: StepResult) -> StepResult:
        """The result, why the field is off logged once each time that changes."""
        if result.reason != self._last_reason and result.reason is not None:
            log.warning("field off: %s", result.reason)
        self._last_reason = result.reason
        return result

    def _step(self, position_um, reference_um) -> StepResult:
        self._coasted = 0
        if self._refused:
            return self._field_off(self._refused)
        n = self.config.horizon
        p0 = np.asarray(position_um, dtype=float)
        refs = np.asarray(reference_um, dtype=float)
        if p0.shape != (2,):
            return self._field_off(f"position has shape {p0.shape}, expected (2,) in um")
        if refs.shape != (n, 2):
            if refs.ndim == 2 and refs.shape[1] == 2:
                return self._field_off(
                    f"reference has {refs.shape[0]} point(s), the horizon needs {n} (r_1..r_N)"
                )
            return self._field_off(f"reference has shape {refs.shape}, expected ({n}, 2) in um")
        if not _finite(p0):
            return self._field_off(f"position {p0.tolist()} is not finite (lost track?)")
        if not _finite(refs):
            return self._field_off("reference contains a non-finite point")
        if self.config.mode == "gp_tabulated":
            self._refresh_table()
        if self.dead_time_periods:
            shifted, refs = self._after_dead_time(p0, refs)
            if shifted is None:
                return self._field_off("model disturbance is not finite at the commands already sent")
            p0 = shifted
        if self.config.mode == "gp_along_horizon":
            return self._along_horizon(p0, refs)
        if self.config.mode == "gp_tabulated":
            return self._along_table(p0, refs)
        velocity, expected = self._held_disturbance()
        if velocity is None:
            return self._field_off(f"model disturbance is not finite at u = {expected.tolist()}")
        velocity = velocity.repeat(n, axis=0)
        solution = self._qp.solve(p0, self.config.dt_s * velocity, refs)
        return self._command(solution, velocity, solves=1, iterations=solution.iterations)

    def _held_disturbance(self) -> tuple[np.ndarray | None, np.ndarray]:
        """The disturbance (1, 2) held over the horizon (None if not finite) and the control it was taken at.

        gp_constant: the paper's "GP mean at the current command": the current command is not known
        before the solve, so take the previous plan's control for now (its second entry), or the
        last applied control when there is no plan yet. none: zero."""
        expected = self._plan[1] if self._plan is not None and len(self._plan) > 1 else self._applied
        if self.config.mode == "none":
            return np.zeros((1, 2)), expected
        return self._disturbance_mean(expected[None]), expected

    def _after_dead_time(self, p0: np.ndarray, refs: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """Where the commands already sent leave the bot when the command sent now starts to move it,
        lead_periods on (by this mode's model; the oldest for its share of the coming period), and the
        reference from then on: lead + 1..N periods on, interpolated between r_k (k periods on), and r_N's
        last step repeated past r_N. Exact for commands held over each period and a reference straight
        between its samples."""
        d = self.dead_time_periods
        velocity = self._pending @ self._gain.T
        if self.config.mode != "none":
            mean = self._disturbance_mean(self._pending)
            if mean is None:
                return None, refs
            velocity = velocity + mean
        last_step = refs[-1] - (refs[-2] if len(refs) > 1 else p0)
        extended = np.vstack([refs, refs[-1] + last_step * np.arange(1, d + 1)[:, None]])
        index, following, fraction = self._reference_index
        later = extended[index] + fraction * (extended[following] - extended[index])
        return p0 + self.config.dt_s * (self.pending_shares @ velocity), later

    def _along_horizon(self, p0: np.ndarray, refs: np.ndarray) -> StepResult:
        """Sequential QPs, each linearising the disturbance along the previous iterate:
        d(u) ~ d(v) + J(v) (u - v), J by forward differences. Run from the previous plan and from
        the start plans together (one batched model call per round of QPs); the plan of least
        cost under the model itself wins, the previous plan's on a tie. When none is solved, once more
        from the rescue plan (`_rescue_plan`)."""
        warm = self._warm_plan()
        outcome = self._sequential_on_model(p0, refs, np.concatenate([warm[None], self._start_plans]))
        if outcome is None:
            return self._field_off("model disturbance is not finite along the planned controls")
        solutions, velocities, solves, iterations = outcome
        rescue = None if any(self._usable(p0, s) for s in solutions) else self._rescue_plan(p0, refs)
        if rescue is not None:
            more = self._sequential_on_model(p0, refs, rescue[0].controls[None])
            if more is None:
                return self._field_off("model disturbance is not finite along the planned controls")
            solutions, velocities = solutions + more[0] + [rescue[0]], velocities + more[1] + [rescue[1]]
            solves, iterations = solves + more[2], iterations + more[3]
        return self._cheapest(p0, refs, solutions, velocities, solves, iterations)

    def _warm_plan(self) -> np.ndarray:
        """The plan to start this step's linearisations at: the last plan one stage on, or the last
        applied control held (no plan yet)."""
        if self._plan is not None:
            return np.vstack([self._plan[1:], self._plan[-1:]])
        return np.repeat(self._applied[None], self.config.horizon, axis=0)

    def _sequential_on_model(
        self, p0: np.ndarray, refs: np.ndarray, plans: np.ndarray
    ) -> tuple[list[QpSolution], list[np.ndarray], int, int] | None:
        """Up to `sequential_iterations` QPs from each of plans (m, N, 2), each linearised at its last iterate
        with the model itself: per plan its last solved iterate (or its first failure) and the disturbance
        it was linearised at, the QPs solved and their iterations; None if the model is not finite."""
        n = self.config.horizon
        plans = plans.copy()
        step_hz = 1e-4 * self.f_max_hz
        # every plan is solved in the first round, so these hold no None once the loop has run
        solutions: list[Any] = [None] * len(plans)
        velocities: list[Any] = [None] * len(plans)
        active = np.ones(len(plans), dtype=bool)
        solves = iterations = 0
        for _ in range(self.config.sequential_iterations):
            rows = np.flatnonzero(active)
            if not len(rows):
                break
            batch = plans[rows]
            probes = np.concatenate([batch, batch + [step_hz, 0.0], batch + [0.0, step_hz]])
            mean = self._disturbance_mean(probes.reshape(-1, 2))
            if mean is None:
                return None
            mean = mean.reshape(3, len(rows), n, 2)
            for j, i in enumerate(rows):
                velocity = mean[0, j]
                jacobian = np.stack([mean[1, j] - velocity, mean[2, j] - velocity], axis=-1) / step_hz
                solution = self._linearised_solve(p0, refs, plans[i], velocity, jacobian)
                solves, iterations = solves + 1, iterations + solution.iterations
                if not solution.solved:
                    active[i] = False
                    if solutions[i] is None:  # a later iterate that fails keeps the one solved before it
                        solutions[i], velocities[i] = solution, velocity
                    continue
                solutions[i], velocities[i] = solution, velocity
                moved = np.abs(solution.controls - plans[i]).max()
                plans[i] = solution.controls
                active[i] = moved > SEQUENTIAL_TOLERANCE_HZ
        return solutions, velocities, solves, iterations

    def _along_table(self, p0: np.ndarray, refs: np.ndarray) -> StepResult:
        """gp_along_horizon at a fraction of the cost: the mean and its Jacobian from the table, and the
        sequential QPs run from the previous plan; then from the start plan (constant at f_max) of least cost
        under the model only if that start, as it is, already beats the previous plan's result (its way
        out of a poor local linearisation); from every start when a plan is at the limit of a model that
        steps out or of a bot far behind (`BEHIND`, `_saturated`), and then the cheapest constant plan on a
        grid is a candidate as it is and refined too (`_cheapest_constant_plan`). The cheapest result wins.
        When none is solved, once more from the rescue plan (`_rescue_plan`)."""
        solutions: list[QpSolution] = []
        velocities: list[np.ndarray] = []
        solves = iterations = 0

        def solve(plan: np.ndarray, velocity: np.ndarray, jacobian: np.ndarray) -> tuple[QpSolution, None]:
            return self._linearised_solve(p0, refs, plan, velocity, jacobian), None

        def refine(plan: np.ndarray) -> QpSolution:
            nonlocal solves, iterations
            solution, _, velocity, more_solves, more_iterations = self._sequential_on_table(plan, solve)
            solutions.append(solution)
            velocities.append(velocity)
            solves, iterations = solves + more_solves, iterations + more_iterations
            return solution

        warm = self._warm_plan()
        first = refine(warm)
        costs = self._model_costs(
            p0,
            refs,
            np.concatenate([first.controls[None] if first.solved else warm[None], self._start_plans]),
        )
        if costs is None:
            return self._field_off("model disturbance is not finite along the planned controls")
        best_start = int(np.argmin(costs)) - 1  # -1: the previous plan's result is the cheapest
        if best_start >= 0:
            refine(self._start_plans[best_start])
        # behind by more than BEHIND times what the reference travels over the horizon: the plan cannot
        # catch up, and a heading taken from a poor linearisation is kept while the bot falls further behind
        behind = math.dist(p0, refs[0]) > BEHIND * math.dist(refs[0], refs[-1])
        if any(self._saturated(s, behind) for s in solutions):  # every other start refined too
            for i, start in enumerate(self._start_plans):
                if i != best_start:
                    refine(start)
            constant = self._cheapest_constant_plan(p0, refs)
            if constant is not None:
                solutions.append(constant[0])
                velocities.append(constant[1])
                refine(constant[0].controls)
        rescue = None if any(self._usable(p0, s) for s in solutions) else self._rescue_plan(p0, refs)
        if rescue is not None:
            refine(rescue[0].controls)
            solutions.append(rescue[0])
            velocities.append(rescue[1])
        return self._cheapest(p0, refs, solutions, velocities, solves, iterations)

    def _cheapest_constant_plan(
        self, p0: np.ndarray, refs: np.ndarray
    ) -> tuple[QpSolution, np.ndarray] | None:
        """The constant plan of least cost under the model (`_constant_plans`: fractions of the limit and the
        model's step-out, over the turn), with its disturbance, as a candidate and a start. At the limit the
        sequential QPs, from the previous plan and from starts at f_max alike, can settle at f_max where
        the model itself says the cellbot is slower than below it: linearised past a step-out, the speed
        falls as the frequency rises, so to go slower they push on to the limit (seed 5's scenario 3, coil
        L/R 19 ms, a plan there costing 332 against 198 for one held at 4 Hz; seed 4's scenarios 7 and 37,
        17 and 19 ms, at f_max to the end of the run with the heading thrown from side to side, 5.3 against
        2.2 for a constant plan at 2.25 Hz; tests/workflow/test_tabulated_campaign_case.py). None when
        the model is not finite there."""
        plans = cast(np.ndarray, self._constant_plans)  # built with the table
        held = self._disturbance_mean(plans[:, 0])  # each plan holds one command: one lookup per plan
        if held is None:
            return None
        paths, mean = cast(
            tuple[np.ndarray, np.ndarray],
            self._model_paths(p0, plans, np.repeat(held[:, None], plans.shape[1], axis=1)),
        )
        best = int(np.argmin(self._path_costs(paths, refs, plans)))
        return QpSolution(plans[best], paths[best], True, "the cheapest constant plan", 0), mean[best]

    def _saturated(self, solution: QpSolution, behind: bool) -> bool:
        """Whether a solved plan's first command is at the frequency limit of a model whose speed falls
        before it (step-out), or while the bot is behind (see `_along_table`): pushed as hard as it can
        where pushing harder is slower, or where only the right heading catches up, the linearisation
        from one start is least to be trusted. Otherwise the limit is where the cellbot is fastest, and
        one start serves."""
        return (
            (self.step_out_hz is not None or behind)
            and solution.solved
            and math.hypot(*solution.controls[0]) >= SATURATED * self.disk.face_distance_hz
        )

    def _rescue_plan(self, p0: np.ndarray, refs: np.ndarray) -> tuple[QpSolution, np.ndarray] | None:
        """When no plan of the step is usable: a plan that is, to send or to linearise at, with its
        disturbance, or None. Without state constraints every solved plan is usable, so there is none
        here (constrained.py has one)."""
        return None

    def _keeps_constraints(self, p0: np.ndarray, controls: np.ndarray) -> bool:
        """Whether the plan's path under the model itself (not a linearisation) keeps the step's state
        constraints; there are none here (constrained.py has them)."""
        return True

    def _usable(self, p0: np.ndarray, solution: QpSolution) -> bool:
        return (
            solution.solved and _finite(solution.controls) and self._keeps_constraints(p0, solution.controls)
        )

    def _sequential_on_table(
        self, plan: np.ndarray, solve: Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[QpSolution, Any]]
    ) -> tuple[QpSolution, Any, np.ndarray, int, int]:
        """Up to `sequential_iterations` QPs, each linearised at the last plan from the table by
        `solve(plan, velocity, jacobian)` (a QpSolution and whatever else that QP gives: the contouring QP's
        progress rates): the last solved (or the first failure) with that, the disturbance it was
        linearised at, the QPs solved and their interior-point iterations."""
        table = cast(DisturbanceTable, self._table)  # built by the step before it plans
        solves = iterations = 0
        solved: tuple[QpSolution, Any, np.ndarray] | None = None
        for _ in range(self.config.sequential_iterations):
            velocity, jacobian = table.mean_and_jacobian(plan)
            solution, extra = solve(plan, velocity, jacobian)
            solves, iterations = solves + 1, iterations + solution.iterations
            if not solution.solved:
                break
            solved = solution, extra, velocity
            moved = np.abs(solution.controls - plan).max()
            plan = solution.controls
            if moved <= SEQUENTIAL_TOLERANCE_HZ:
                break
        if solved is not None:  # a later linearisation that fails keeps the plan solved before it
            solution, extra, velocity = solved
        return solution, extra, velocity, solves, iterations

    def _linearised_solve(
        self, p0: np.ndarray, refs: np.ndarray, plan: np.ndarray, velocity: np.ndarray, jacobian: np.ndarray
    ) -> QpSolution:
        """The QP with the disturbance linearised at `plan`: d(u) ~ velocity + jacobian (u - plan)."""
        self._qp.set_gains(self._gain + jacobian)
        return self._qp.solve(p0, linearised_offsets(self.config.dt_s, plan, velocity, jacobian), refs)

    def _cheapest(
        self,
        p0: np.ndarray,
        refs: np.ndarray,
        solutions: list[QpSolution],
        velocities: list[np.ndarray],
        solves: int,
        iterations: int,
    ) -> StepResult:
        """The command of the usable plan of least cost under the model (the first on a tie)."""
        solved = [i for i, s in enumerate(solutions) if self._usable(p0, s)]
        if not solved:  # the field goes off: say why, the solver's verdict first
            failed = [i for i, s in enumerate(solutions) if not (s.solved and _finite(s.controls))]
            if not failed:
                return self._field_off(
                    "every plan solved crosses a tightened constraint under the model itself (the QP's "
                    "linearisation of the model did not)"
                )
            return self._command(solutions[failed[0]], velocities[failed[0]], solves, iterations)
        if len(solved) == 1:
            return self._command(solutions[solved[0]], velocities[solved[0]], solves, iterations)
        costs = self._model_costs(p0, refs, np.stack([solutions[i].controls for i in solved]))
        if costs is None:
            return self._field_off("model disturbance is not finite along the planned controls")
        best = solved[int(np.argmin(costs))]
        return self._command(solutions[best], velocities[best], solves, iterations)

    def _model_paths(
        self, p0: np.ndarray, controls: np.ndarray, mean: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The paths (m, N, 2) of plans (m, N, 2) under the model itself, G u + d(u) (not a linearisation),
        and the disturbance (m, N, 2) along them (`mean`, when the caller has it); None if the model is
        not finite there."""
        if mean is None:
            mean = self._disturbance_mean(controls.reshape(-1, 2))
            if mean is None:
                return None
            mean = mean.reshape(controls.shape)
        return p0 + self.config.dt_s * np.cumsum(controls @ self._gain.T + mean, axis=1), mean

    def _model_costs(self, p0: np.ndarray, refs: np.ndarray, controls: np.ndarray) -> np.ndarray | None:
        """The MPC cost of plans (m, N, 2) with the model's own velocity, G u + d(u), not a linearisation."""
        paths = self._model_paths(p0, controls)
        return None if paths is None else self._path_costs(paths[0], refs, controls)

    def _path_costs(self, paths: np.ndarray, refs: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """The MPC cost (m,) of plans (m, N, 2) whose paths are (m, N, 2)."""
        error = paths - refs
        return np.einsum("mti,tij,mtj->m", error, self._weights, error) + np.einsum(
            "mti,ij,mtj->m", controls, self.config.r, controls
        )

    def _disturbance_mean(self, u: np.ndarray) -> np.ndarray | None:
        mean = np.asarray(self._mean_of(u) if self._mean_of else self.model.disturbance(u)[0], dtype=float)
        if mean.shape != u.shape:
            raise ValueError(
                f"model.disturbance returned mean of shape {mean.shape} for controls of shape {u.shape}"
            )
        return mean if _finite(mean) else None

    def _command(
        self, solution: QpSolution, velocity: np.ndarray, solves: int, iterations: int
    ) -> StepResult:
        if not solution.solved:
            return self._field_off(f"QP not solved (PIQP status {solution.status})")
        if not _finite(solution.controls):  # the path is finite when the controls are
            return self._field_off("QP returned a non-finite solution")
        u0 = self.disk.clip(solution.controls[0])
        command = FieldCommand.from_control(u0, self.config.amplitude)
        self._sent(u0)
        self._plan = solution.controls
        return StepResult(
            command, None, solution.status, solution.controls, solution.path_um, velocity, solves, iterations
        )

    def _sent(self, u: np.ndarray) -> None:
        self._applied = u
        if self.dead_time_periods:
            self._pending = np.vstack([self._pending[1:], u[None]])

    def _field_off(self, reason: str) -> StepResult:
        self._sent(np.zeros(2))
        self._plan = None
        return StepResult(FieldCommand.field_off(), reason, "field_off")


def linearised_offsets(
    dt_s: float, plan: np.ndarray, velocity: np.ndarray, jacobian: np.ndarray
) -> np.ndarray:
    """Stage offsets (N, 2) of the disturbance linearised at `plan`, d(u) ~ velocity + jacobian (u - plan):
    dt (velocity - jacobian plan); the QP adds dt jacobian u through its gains."""
    return dt_s * (velocity - np.einsum("tij,tj->ti", jacobian, plan))


def _finite(values: np.ndarray) -> bool:
    """np.isfinite(values).all() at a third of its cost on a step's few numbers: a sum of floats is
    finite only if every term is, and only a sum that overflowed needs the exact check."""
    return math.isfinite(sum(values.ravel().tolist())) or bool(np.isfinite(values).all())
