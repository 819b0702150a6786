"""Path following (model predictive contouring): follow the path's geometry, slow down when the cellbot cannot keep up.

The tracking MPC chases the time-indexed point r(t); when the schedule is faster than the
cellbot can roll, that point runs away and the plan cuts across the path towards it. Here
the point on the path is a decision: a progress s (arc length, um) with rate v_t (um/s) per
stage, s_{t+1} = s_t + dt v_t, 0 <= v_t <= v_max. Around the previous plan's progress
s_bar_t the path is linearised, r(s_t) ~ r(s_bar_t) + tau_t (s_t - s_bar_t), and the error
e_t = p_t - r(s_t) is split into its contour part (along the normal n_t) and its lag part
(along the tangent tau_t). Cost per stage:

    gamma^(t-1) (q_c (n_t' e_t)^2 + q_l (tau_t' e_t)^2) + u_t' R u_t + w_v (v_t - v_target)^2

a dense QP over 3N variables (PIQP), with the frequency polygon on u. The disturbance
follows the rig's [control] mode: none, or held at the previous plan's control
(gp_constant): one QP a step; or, for gp_tabulated and gp_along_horizon, linearised along
the previous plan on the table of the model's mean, d(u_t) ~ d(v_t) + J_t (u_t - v_t), and
re-linearised at each solution for up to `sequential_iterations` QPs, once more from the
cheapest constant start plan when that beats the result, as the tracking MPC's gp_tabulated
does (the held form tracks worse on rigs whose disturbance changes with the heading).

The target rate is the path speed plus a catch-up term towards the schedule, capped at
v_max. On schedule q_l and w_v are high (ContouringSettings.on_time_*), so the progress
keeps the schedule and the mode tracks as the MPC does; as the progress falls behind, or
where the path ahead is faster than the model's top speed along it, they fall to the low
values: the progress slows, the contour weight keeps the cellbot on the path, and w_v sets
how hard it is pushed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, cast

import numpy as np
import piqp
from scipy.linalg import block_diag

from ..settings_file import check_bounds, setting
from .config import MpcConfig
from .controller import ActuationModel, MpcController, StepResult, linearised_offsets
from .feasibility import top_speeds
from .frequency_disk import FrequencyDisk
from .references import ArcLengthPath
from .tracking_qp import QpSolution


@dataclass(frozen=True)
class ContouringSettings:
    """Weights of the contouring cost and the progress limits (bounds checked as every setting's are)."""

    contour_weight: float = setting(1.0, "q_c (1/um^2): distance across the path", above=0.0)
    lag_weight: float = setting(0.1, "q_l (1/um^2): distance along the path, behind the schedule", above=0.0)
    progress_weight: float = setting(
        0.03, "w_v (1/(um/s)^2): pull of the progress rate towards its target, behind the schedule", above=0.0
    )
    on_time_lag_weight: float = setting(1.0, "q_l (1/um^2) while on schedule (tracks as the MPC)", above=0.0)
    on_time_progress_weight: float = setting(0.3, "w_v (1/(um/s)^2) while on schedule", above=0.0)
    behind_um: float = setting(
        2.0,
        "the weights go from the on-time ones to the others as the progress falls this far behind",
        above=0.0,
    )
    on_time_speed_fraction: float = setting(
        0.9,
        "the on-time weights hold where the path speed is at most this fraction of the model's top speed "
        "along the horizon's stretch of path; from the top speed on, the others",
        above=0.0,
        maximum=0.99,
    )
    catch_up_s: float = setting(
        0.5, "the target rate closes the gap to the schedule in about this time (s)", above=0.0
    )
    max_progress_ratio: float = setting(
        1.2, "v_max over the path speed (how fast the progress may catch up)", minimum=1.0
    )

    def __post_init__(self) -> None:
        check_bounds(self)


HELD_MODES = ("none", "gp_constant")  # modes whose disturbance is one value over the horizon


class StepPath(NamedTuple):
    """One step's path terms: the path linearised at s_bar (points and unit tangents (N, 2) there), the
    progress now, the target and top progress rate, and the lag and progress weights in force."""

    points_um: np.ndarray
    tangents: np.ndarray
    progress_bar_um: np.ndarray
    progress_um: float
    target_rate_um_s: float
    max_rate_um_s: float
    lag_weight: float
    progress_weight: float


class ContouringQP:
    """The contouring QP of one step over x = [u_0..u_{N-1}, v_0..v_{N-1}] (see the module docstring)."""

    def __init__(
        self, gain: np.ndarray, config: MpcConfig, disk: FrequencyDisk, settings: ContouringSettings
    ):
        n, dt = config.horizon, config.dt_s
        self.horizon, self.dt_s, self.settings = n, dt, settings
        self._gain = np.asarray(gain, dtype=float)
        self._cumulative = np.kron(np.tril(np.ones((n, n))), np.eye(2))
        self._path_from_controls = self._cumulative @ np.kron(np.eye(n), dt * self._gain)
        self._progress_from_rates = dt * np.tril(np.ones((n, n)))
        self.discount = config.gamma ** np.arange(n)  # gamma^(t-1) per stage
        self._fixed_hessian = np.zeros((3 * n, 3 * n))
        self._fixed_hessian[: 2 * n, : 2 * n] = np.kron(np.eye(n), config.r)
        rows = disk.rows_per_step * n
        faces = np.hstack([np.kron(np.eye(n), disk.face_normals), np.zeros((rows, n))]) if rows else None
        limit = np.full(rows, disk.face_distance_hz) if rows else None
        self._lower = np.concatenate([np.full(2 * n, -disk.face_distance_hz), np.zeros(n)])
        self._upper = np.concatenate([np.full(2 * n, disk.face_distance_hz), np.zeros(n)])
        self._solver = piqp.DenseSolver()
        self._solver.setup(
            np.eye(3 * n),
            np.zeros(3 * n),
            None,
            None,
            None if faces is None else np.asfortranarray(faces),
            None if limit is None else -limit,
            limit,
            self._lower,
            self._upper,
        )

    def solve(
        self,
        p0_um: np.ndarray,
        offsets_um: np.ndarray,
        step: StepPath,
        jacobians: np.ndarray | None = None,
    ) -> tuple[QpSolution, np.ndarray]:
        """Plan from p0 with stage offsets o (N, 2) along the step's path; the stage velocity is
        G u_t + J_t u_t + o_t / dt with the disturbance's Jacobians J (N, 2, 2), none by default.
        Returns the solution (controls, positions) and the progress rates (N,)."""
        n, s = self.horizon, self.settings
        tangents = step.tangents
        path_from_controls = self._path_from_controls
        if jacobians is not None:
            path_from_controls = self._cumulative @ block_diag(*(self.dt_s * (self._gain + jacobians)))
        stacked_tangents = np.zeros((2 * n, n))
        stacked_tangents[2 * np.arange(n), np.arange(n)] = tangents[:, 0]
        stacked_tangents[2 * np.arange(n) + 1, np.arange(n)] = tangents[:, 1]
        error_matrix = np.hstack([path_from_controls, -stacked_tangents @ self._progress_from_rates])
        base = (
            p0_um
            + (self._cumulative @ offsets_um.ravel()).reshape(n, 2)
            - step.points_um
            + tangents * (step.progress_bar_um - step.progress_um)[:, None]
        ).ravel()
        normals = np.column_stack([-tangents[:, 1], tangents[:, 0]])
        blocks = self.discount[:, None, None] * (
            s.contour_weight * normals[:, :, None] * normals[:, None, :]
            + step.lag_weight * tangents[:, :, None] * tangents[:, None, :]
        )
        weights = np.zeros((2 * n, 2 * n))
        for t in range(n):
            weights[2 * t : 2 * t + 2, 2 * t : 2 * t + 2] = blocks[t]
        weighted = error_matrix.T @ weights
        hessian = weighted @ error_matrix + self._fixed_hessian
        hessian[2 * n :, 2 * n :] += step.progress_weight * np.eye(n)
        linear = weighted @ base
        linear[2 * n :] -= step.progress_weight * step.target_rate_um_s
        self._upper[2 * n :] = step.max_rate_um_s
        self._solver.update(P=np.asfortranarray(0.5 * (hessian + hessian.T)), c=linear, x_u=self._upper)
        status = self._solver.solve()
        result = self._solver.result
        x = np.array(result.x)
        controls = x[: 2 * n].reshape(n, 2)
        path = (
            p0_um
            + (self._cumulative @ offsets_um.ravel()).reshape(n, 2)
            + (path_from_controls @ x[: 2 * n]).reshape(n, 2)
        )
        solution = QpSolution(controls, path, status == piqp.PIQP_SOLVED, status.name, result.info.iter)
        return solution, x[2 * n :]


class ContouringController(MpcController):
    """The MPC with a progress variable: `step(position_um)` follows `path` to `end_um` (arc length: an
    open path's end, where its progress stops, or `laps` times round a closed one, whose progress runs on
    through its end as through its start unless it is late: a run ends there, ContouringPolicy); the
    disturbance by config.mode (the module docstring)."""

    def __init__(
        self,
        config: MpcConfig,
        model: ActuationModel,
        path: ArcLengthPath,
        settings: ContouringSettings | None = None,
        *,
        laps: int = 1,
    ):
        self.path = path
        self.end_um = (laps if path.closed else 1) * path.length_um
        self.settings = settings or ContouringSettings()
        super().__init__(config, model)

    def _install(self, model: ActuationModel) -> None:
        super()._install(model)
        self._contouring_qp = ContouringQP(self._gain, self.config, self.disk, self.settings)
        self._top_speeds = top_speeds(model, self.f_max_hz)

    def reset(self) -> None:
        """Back to the path's start, with no plan (a new run)."""
        super().reset()
        self.progress_um = 0.0
        self.periods = 0
        self._rates: np.ndarray | None = None

    def step(self, position_um: np.ndarray, reference_um: np.ndarray | None = None) -> StepResult:
        """The command for now from the position p_0 (2,) in um; the reference comes from the path."""
        result = super().step(position_um, cast(np.ndarray, reference_um))  # _step reads the path, not this
        self.periods += 1
        return result

    def _step(self, position_um, _reference_um) -> StepResult:
        if self._refused:
            return self._field_off(self._refused)
        cfg = self.config
        n, dt = cfg.horizon, cfg.dt_s
        p0 = np.asarray(position_um, dtype=float)
        if p0.shape != (2,):
            return self._field_off(f"position has shape {p0.shape}, expected (2,) in um")
        if not np.all(np.isfinite(p0)):
            return self._field_off(f"position {p0.tolist()} is not finite (lost track?)")
        along = cfg.mode not in HELD_MODES
        if along:
            self._refresh_table()
        if self.dead_time_periods:
            shifted, _ = self._after_dead_time(p0, np.zeros((n, 2)))
            if shifted is None:
                return self._field_off("model disturbance is not finite at the commands already sent")
            p0 = shifted
        speed = self.path.speed_um_s
        max_rate = speed * self.settings.max_progress_ratio
        schedule = speed * (self.periods + self.lead_periods) * dt
        # the progress stops at the end of an open path, and of a closed one that is behind its schedule
        # (slowing into the end keeps a late cellbot on the path there; on time, it runs through)
        if not self.path.closed or schedule >= self.end_um:
            max_rate = min(max_rate, max(0.0, self.end_um - self.progress_um) / (n * dt))
        target = float(
            np.clip(speed + (schedule - self.progress_um) / self.settings.catch_up_s, 0.0, max_rate)
        )
        rates = (
            np.concatenate([self._rates[1:], self._rates[-1:]])
            if self._rates is not None
            else np.full(n, target)
        )
        progress_bar = self.progress_um + dt * np.cumsum(np.minimum(rates, max_rate))
        points, tangents = self.path.at_arc(progress_bar)
        s = self.settings
        # on time and able to keep up along the coming stretch: track; behind or unable: follow the path
        keeping_up = (1.0 - speed / max(float(self._top_speeds.along(tangents).min()), 1e-9)) / (
            1.0 - s.on_time_speed_fraction
        )
        on_time = float(np.clip(min(1.0 - (schedule - self.progress_um) / s.behind_um, keeping_up), 0.0, 1.0))
        path = StepPath(
            points,
            tangents,
            progress_bar,
            self.progress_um,
            target,
            max_rate,
            s.lag_weight + on_time * (s.on_time_lag_weight - s.lag_weight),
            s.progress_weight + on_time * (s.on_time_progress_weight - s.progress_weight),
        )
        if along:
            solution, rates, velocity, solves, iterations = self._along_plan(p0, path)
        else:
            held, expected = self._held_disturbance()
            if held is None:
                return self._field_off(f"model disturbance is not finite at u = {expected.tolist()}")
            velocity = held.repeat(n, axis=0)
            solution, rates = self._contouring_qp.solve(p0, dt * velocity, path)
            solves, iterations = 1, solution.iterations
        result = self._command(solution, velocity, solves=solves, iterations=iterations)
        if result.ok:
            self._rates = np.clip(rates, 0.0, max_rate)
            self.progress_um += dt * float(self._rates[0])
        return result

    def _along_plan(
        self, p0: np.ndarray, path: StepPath
    ) -> tuple[QpSolution, np.ndarray, np.ndarray, int, int]:
        """The disturbance along the plan, as the tracking MPC's gp_tabulated takes it: sequential QPs from
        the previous plan; then from the start plan (constant at f_max) of least cost under the model, if
        that start as it is beats the first result (its way out of a poor local linearisation). The solved
        result of least cost under the model wins: its solution, progress rates, the disturbance it was
        linearised at, the QPs solved and their interior-point iterations."""
        dt = self.config.dt_s

        def solve(
            plan: np.ndarray, velocity: np.ndarray, jacobian: np.ndarray
        ) -> tuple[QpSolution, np.ndarray]:
            offsets = linearised_offsets(dt, plan, velocity, jacobian)
            return self._contouring_qp.solve(p0, offsets, path, jacobians=jacobian)

        warm = self._warm_plan()
        first = self._sequential_on_table(warm, solve)
        solution, rates = first[0], first[1]
        plans = np.concatenate(
            [solution.controls[None] if solution.solved else warm[None], self._start_plans]
        )
        costs = self._model_costs_along(p0, path, plans, rates)
        best_start = int(np.argmin(costs))
        if not best_start:
            return first
        second = self._sequential_on_table(self._start_plans[best_start - 1], solve)
        if not second[0].solved:
            return first
        solves, iterations = first[3] + second[3], first[4] + second[4]
        # the first result's cost is costs[0] (its plan with its own rates)
        if (
            solution.solved
            and costs[0] <= self._model_costs_along(p0, path, second[0].controls[None], second[1])[0]
        ):
            return (*first[:3], solves, iterations)
        return (*second[:3], solves, iterations)

    def _model_costs_along(
        self, p0: np.ndarray, path: StepPath, controls: np.ndarray, rates: np.ndarray
    ) -> np.ndarray:
        """The contouring cost of plans (m, N, 2), all with progress rates (N,), with the model's own
        velocity G u + d(u) and the path itself, not their linearisations (inf where not finite)."""
        cfg, s = self.config, self.settings
        predicted = self._model_paths(p0, controls)
        if predicted is None:
            return np.full(len(controls), np.inf)
        rates = np.clip(rates, 0.0, path.max_rate_um_s)
        points, tangents = self.path.at_arc(path.progress_um + cfg.dt_s * np.cumsum(rates))
        error = predicted[0] - points
        along = np.einsum("mti,ti->mt", error, tangents)
        across = error[..., 1] * tangents[:, 0] - error[..., 0] * tangents[:, 1]
        return (
            (self._contouring_qp.discount * (s.contour_weight * across**2 + path.lag_weight * along**2)).sum(
                axis=1
            )
            + np.einsum("mti,ij,mtj->m", controls, cfg.r, controls)
            + path.progress_weight * ((rates - path.target_rate_um_s) ** 2).sum()
        )
