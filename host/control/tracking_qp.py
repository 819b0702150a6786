"""The tracking QP of one MPC step, solved by PIQP with one persistent solver.

Model over the horizon (t = 0..N-1): p_{t+1} = p_t + dt_s * K_t u_t + o_t, where K_t is
the stage's actuation gain (the learned gain matrix, plus the disturbance's Jacobian
when re-linearised) and o_t the stage's known displacement (dt_s times the
disturbance, minus the linearisation's constant). Cost: sum_{t=1..N}
gamma^(t-1) (p_t - r_t)' Q (p_t - r_t) + sum_{t=0..N-1} u_t' R u_t, subject to
u_t inside the frequency polygon.

Two formulations of the same problem:
- CondensedTrackingQP eliminates the positions: 2N variables, a dense Hessian that
  depends only on K, dt, N, gamma, Q, R, so each step updates only the linear
  term. Fastest for short horizons.
- SparseTrackingQP keeps the positions as variables with the dynamics as equality
  constraints: 4N variables but banded, so it scales linearly with N.

PIQP is an interior-point method: it cannot warm start, so `update` + `solve` on the
set-up solver is the whole per-step cost.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import piqp
import scipy.sparse as sp

from .frequency_disk import FrequencyDisk


class QpSolution(NamedTuple):
    """Planned controls u_0..u_{N-1} (Hz), predicted positions p_1..p_N (um), solver outcome."""

    controls: np.ndarray
    path_um: np.ndarray
    solved: bool
    status: str
    iterations: int


def stage_weights(q: np.ndarray, gamma: float, horizon: int) -> np.ndarray:
    """gamma^(t-1) Q for the predicted positions p_1..p_N, shape (N, 2, 2)."""
    return gamma ** np.arange(horizon)[:, None, None] * q


def _block_diag(blocks: np.ndarray) -> np.ndarray:
    n = len(blocks)
    out = np.zeros((n, 2, n, 2))
    out[np.arange(n), :, np.arange(n), :] = blocks
    return out.reshape(2 * n, 2 * n)


def _checked_gains(gains: np.ndarray, horizon: int) -> np.ndarray:
    gains = np.asarray(gains, dtype=float)
    if gains.shape != (horizon, 2, 2):
        raise ValueError(f"stage gains have shape {gains.shape}, expected ({horizon}, 2, 2)")
    return gains


def _solution(result, controls: np.ndarray, path_um: np.ndarray, status) -> QpSolution:
    return QpSolution(controls, path_um, status == piqp.PIQP_SOLVED, status.name, result.info.iter)


class CondensedTrackingQP:
    """Controls-only QP: minimise U' H U + 2 U' F e with e = stacked (p0 + cumsum o - r)."""

    def __init__(
        self, gains: np.ndarray, dt_s: float, q: np.ndarray, r: np.ndarray, gamma: float, disk: FrequencyDisk
    ):
        self.horizon = len(gains)
        self.dt_s = dt_s
        self.disk = disk
        n = self.horizon
        self._weights = _block_diag(stage_weights(q, gamma, n))
        self._control_weights = _block_diag(np.repeat(r[None], n, axis=0))
        # Stacked positions = E p0 + S o + S blockdiag(dt K_t) U, E = stacked identities, S = cumulative sum.
        self._cumulative = np.kron(np.tril(np.ones((n, n))), np.eye(2))
        self._stacked_identity = np.tile(np.eye(2), (n, 1))
        bound = np.full(2 * n, disk.face_distance_hz)
        rows = disk.rows_per_step * n
        self._constraints = np.asfortranarray(np.kron(np.eye(n), disk.face_normals)) if rows else None
        limit = np.full(rows, disk.face_distance_hz) if rows else None
        # One preallocated buffer [r, p0, o, U]: c is a product with its first part, the path with
        # its last, so a step fills it in place instead of concatenating new arrays.
        self._stacked = np.zeros(6 * n + 2)
        self._refs_in = self._stacked[: 2 * n].reshape(n, 2)
        self._p0_in = self._stacked[2 * n : 2 * n + 2]
        self._offsets_in = self._stacked[2 * n + 2 : 4 * n + 2].reshape(n, 2)
        self._controls_in = self._stacked[4 * n + 2 :]
        self._linear_inputs, self._path_inputs = self._stacked[: 4 * n + 2], self._stacked[2 * n :]
        self._c = np.zeros(2 * n)
        self._set_gain_matrices(gains)
        self._solver = piqp.DenseSolver()
        self._solver.setup(
            np.asfortranarray(self._hessian),
            np.zeros(2 * n),
            None,
            None,
            self._constraints,
            None if limit is None else -limit,
            limit,
            -bound,
            bound,
        )

    def _set_gain_matrices(self, gains: np.ndarray) -> None:
        gains = _checked_gains(gains, self.horizon)
        path_from_controls = self._cumulative @ _block_diag(self.dt_s * gains)
        linear_from_error = path_from_controls.T @ self._weights
        hessian = linear_from_error @ path_from_controls + self._control_weights
        self._hessian = 0.5 * (hessian + hessian.T)
        # c = F (E p0 + S o - r) and the path, each as one product with the stacked inputs (columns in their order).
        self._linear_term = np.hstack(
            [
                -linear_from_error,
                linear_from_error @ self._stacked_identity,
                linear_from_error @ self._cumulative,
            ]
        )
        self._path_term = np.hstack([self._stacked_identity, self._cumulative, path_from_controls])

    def set_gains(self, gains: np.ndarray) -> None:
        """New stage gains (re-linearisation): rebuilds the Hessian and swaps it into the solver."""
        self._set_gain_matrices(gains)
        self._solver.update(P=np.asfortranarray(self._hessian))

    @property
    def hessian(self) -> np.ndarray:
        """P of the QP in PIQP's form 1/2 x'Px + c'x (for running the same problem in another solver)."""
        return self._hessian

    @property
    def face_rows(self) -> np.ndarray | None:
        """Polygon rows G with -d <= G x <= d, d = disk.face_distance_hz (the bounds cover the rest)."""
        return self._constraints

    def linear_term(self, p0_um: np.ndarray, offsets_um: np.ndarray, refs_um: np.ndarray) -> np.ndarray:
        """c of the QP for this step."""
        self._load(p0_um, offsets_um, refs_um)
        return self._linear_term @ self._linear_inputs

    def predicted_path(self, p0_um: np.ndarray, offsets_um: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """p_1..p_N (N, 2) under controls (2N,)."""
        self._p0_in[...], self._offsets_in[...] = p0_um, offsets_um
        return self._path(controls)

    def solve(self, p0_um: np.ndarray, offsets_um: np.ndarray, refs_um: np.ndarray) -> QpSolution:
        """Plan from p0 (2,) with stage offsets o (N, 2) towards r_1..r_N (N, 2), all in um."""
        self._load(p0_um, offsets_um, refs_um)
        np.dot(self._linear_term, self._linear_inputs, out=self._c)
        self._solver.update(None, self._c)  # c only, by position (parsing the keyword costs a microsecond)
        status = self._solver.solve()
        result = self._solver.result
        controls = np.array(result.x)  # a copy: the solver reuses its result buffer on the next solve
        return _solution(result, controls.reshape(-1, 2), self._path(controls), status)

    def _load(self, p0_um: np.ndarray, offsets_um: np.ndarray, refs_um: np.ndarray) -> None:
        self._refs_in[...], self._p0_in[...], self._offsets_in[...] = refs_um, p0_um, offsets_um

    def _path(self, controls: np.ndarray) -> np.ndarray:
        """The path from the loaded p0 and offsets, as a new array (a solution must not alias the buffer)."""
        self._controls_in[...] = controls
        return np.dot(self._path_term, self._path_inputs).reshape(-1, 2)


class SparseTrackingQP:
    """QP over x = [u_0, p_1, u_1, p_2, ...] with the dynamics as equality constraints."""

    def __init__(
        self, gains: np.ndarray, dt_s: float, q: np.ndarray, r: np.ndarray, gamma: float, disk: FrequencyDisk
    ):
        self.horizon = n = len(gains)
        self.dt_s = dt_s
        self.disk = disk
        self._weights = stage_weights(q, gamma, n)
        u_index = 4 * np.arange(n)[:, None] + np.arange(2)  # (N, 2) columns of u_t
        p_index = u_index + 2  # columns of p_{t+1}
        self._u_index, self._p_index = u_index, p_index
        hessian = np.zeros((4 * n, 4 * n))
        for t in range(n):
            hessian[np.ix_(u_index[t], u_index[t])] = r
            hessian[np.ix_(p_index[t], p_index[t])] = self._weights[t]
        rows = disk.rows_per_step
        constraints = np.zeros((rows * n, 4 * n))
        for t in range(n):
            constraints[np.ix_(rows * t + np.arange(rows), u_index[t])] = disk.face_normals
        limit = np.full(rows * n, disk.face_distance_hz)
        x_bound = np.full(4 * n, np.inf)
        x_bound[u_index.ravel()] = disk.face_distance_hz
        self._solver = piqp.SparseSolver()
        self._solver.setup(
            sp.csc_matrix(np.triu(hessian)),
            np.zeros(4 * n),
            self._dynamics(gains),
            np.zeros(2 * n),
            sp.csc_matrix(constraints) if rows else None,
            -limit if rows else None,
            limit if rows else None,
            -x_bound,
            x_bound,
        )

    def _dynamics(self, gains: np.ndarray) -> sp.csc_matrix:
        """Rows of p_{t+1} - p_t - dt K_t u_t = o_t; every K_t entry is stored, even a zero, so update keeps the pattern."""
        gains = _checked_gains(gains, self.horizon)
        rows, cols, vals = [], [], []
        for t in range(self.horizon):
            eq = 2 * t + np.arange(2)
            rows.append(eq)
            cols.append(self._p_index[t])
            vals.append(np.ones(2))
            if t:
                rows.append(eq)
                cols.append(self._p_index[t - 1])
                vals.append(-np.ones(2))
            for j in range(2):
                rows.append(eq)
                cols.append(np.full(2, self._u_index[t][j]))
                vals.append(-self.dt_s * gains[t][:, j])
        matrix = sp.coo_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(2 * self.horizon, 4 * self.horizon),
        )
        return matrix.tocsc()

    def set_gains(self, gains: np.ndarray) -> None:
        """New stage gains (re-linearisation): swaps the dynamics rows into the solver."""
        self._solver.update(A=self._dynamics(gains))

    def solve(self, p0_um: np.ndarray, offsets_um: np.ndarray, refs_um: np.ndarray) -> QpSolution:
        c = np.zeros(4 * self.horizon)
        c[self._p_index] = -np.einsum("tij,tj->ti", self._weights, refs_um)
        b = np.array(offsets_um, dtype=float)
        b[0] += p0_um
        self._solver.update(c=c, b=b.ravel())
        status = self._solver.solve()
        result = self._solver.result
        x = result.x
        return _solution(result, x[self._u_index], x[self._p_index], status)
