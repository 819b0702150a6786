"""The tracking MPC kept inside a workspace and out of keep-out zones, with chance constraints.

The same controller and modes (none, gp_constant, gp_along_horizon) as MpcController, with
the tracking QP's positions also held to the half-planes of constraints.py at every
stage, linearised at the previous plan's predicted path and tightened by the position
std the model predicts along it. When no plan meets them, PIQP reports the problem
infeasible and the controller turns the field off and says so: it never sends a plan
that crosses a tightened constraint.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import piqp

from .config import MpcConfig
from .constraints import Workspace
from .controller import ActuationModel, MpcController
from .frequency_disk import FrequencyDisk
from .tracking_qp import CondensedTrackingQP, QpSolution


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
        std_of: Callable[[np.ndarray], np.ndarray],
    ):
        super().__init__(gains, dt_s, q, r, gamma, disk)
        self.workspace = workspace
        self._std_of = std_of  # velocity std (N, 2) at planned controls (N, 2)
        self._previous: QpSolution | None = None
        self.last_rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def forget(self) -> None:
        """Drop the previous plan (the next linearisation starts at the current position)."""
        self._previous = None

    def solve(self, p0_um: np.ndarray, offsets_um: np.ndarray, refs_um: np.ndarray) -> QpSolution:
        n, dt = self.horizon, self.dt_s
        if self._previous is not None:
            predicted = np.vstack([self._previous.path_um[1:], self._previous.path_um[-1:]])
            planned = np.vstack([self._previous.controls[1:], self._previous.controls[-1:]])
        else:
            predicted, planned = np.repeat(np.asarray(p0_um, float)[None], n, axis=0), np.zeros((n, 2))
        std = np.asarray(self._std_of(planned), dtype=float).max(axis=1)
        sigma = dt * np.sqrt(np.cumsum(std**2))
        stages, normals, bounds = self.workspace.half_planes(predicted, sigma)
        self.last_rows = (stages, normals, bounds)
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
                f"{100 * self.workspace.probability:g} % probability"
            )
        )
        solution = QpSolution(
            controls.reshape(-1, 2), self._path(controls), solved, name, solver.result.info.iter
        )
        self._previous = solution if solved else None
        return solution


class ConstrainedController(MpcController):
    """MpcController whose plans respect `workspace` (walls, keep-out zones) with its stated probability."""

    def __init__(self, config: MpcConfig, model: ActuationModel, workspace: Workspace):
        self.workspace = workspace
        super().__init__(config, model)

    def _install(self, model: ActuationModel) -> None:
        super()._install(model)
        gains = np.repeat(self._gain[None], self.config.horizon, axis=0)
        cfg = self.config
        self._qp = ConstrainedTrackingQP(
            gains,
            cfg.dt_s,
            cfg.q,
            cfg.r,
            cfg.gamma,
            self.disk,
            self.workspace,
            lambda u: np.asarray(self.model.disturbance(u)[1], dtype=float),
        )

    def reset(self) -> None:
        super().reset()
        qp = getattr(self, "_qp", None)
        if isinstance(qp, ConstrainedTrackingQP):  # not yet while the base installs
            qp.forget()
