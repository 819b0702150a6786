"""An independent solution of the MPC step problem: simulate, scipy's SLSQP, then exact polishing.

Builds the map from controls to positions by simulating the Euler dynamics one
basis vector at a time (no condensing formulas shared with the code under test),
and minimises the same cost under the same polygon with scipy.optimize.minimize.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize


def simulate(p0, gains, offsets, controls, dt_s):
    """p_1..p_N of p_{t+1} = p_t + dt K_t u_t + o_t."""
    p, path = np.array(p0, dtype=float), []
    for gain, offset, u in zip(gains, offsets, controls):
        p = p + dt_s * gain @ u + offset
        path.append(p)
    return np.array(path)


def solve_reference(p0, refs, gains, offsets, dt_s, q, r, gamma, face_normals_all, face_distance):
    """Minimiser U (N, 2) of sum gamma^(t-1)|p_t - r_t|_Q^2 + sum |u_t|_R^2 s.t. n . u_t <= d for all faces."""
    n = len(refs)
    base = simulate(p0, gains, offsets, np.zeros((n, 2)), dt_s).ravel()
    columns = []
    for k in range(2 * n):
        unit = np.zeros(2 * n)
        unit[k] = 1.0
        columns.append(simulate(p0, gains, offsets, unit.reshape(n, 2), dt_s).ravel() - base)
    path_map = np.array(columns).T
    weight = np.zeros((2 * n, 2 * n))
    for t in range(n):
        weight[2 * t : 2 * t + 2, 2 * t : 2 * t + 2] = gamma**t * q
    control_weight = np.kron(np.eye(n), r)
    error0 = base - refs.ravel()
    hessian = path_map.T @ weight @ path_map + control_weight
    gradient0 = path_map.T @ weight @ error0

    scale = 1.0 / (np.abs(hessian).max() + np.abs(gradient0).max())  # SLSQP wants a well-scaled cost

    def cost(x):
        return scale * (x @ hessian @ x + 2 * gradient0 @ x)

    def jac(x):
        return 2 * scale * (hessian @ x + gradient0)

    faces = np.kron(np.eye(n), face_normals_all)
    constraint = {"type": "ineq", "fun": lambda x: face_distance - faces @ x, "jac": lambda x: -faces}
    result = minimize(
        cost,
        np.zeros(2 * n),
        jac=jac,
        constraints=[constraint],
        method="SLSQP",
        options={"ftol": 1e-12, "maxiter": 1000},
    )
    assert result.success, result.message
    return _polished(result.x, hessian, gradient0, faces, face_distance).reshape(n, 2)


def _polished(x, hessian, gradient, faces, face_distance):
    """SLSQP stops on cost changes, which cannot resolve 1e-6 in u at this cost scale: solve the
    KKT system of the active set it found exactly (as OSQP's polishing does)."""
    active = faces[faces @ x > face_distance - 1e-7]
    k = len(active)
    kkt = np.block([[hessian, active.T], [active, np.zeros((k, k))]])
    rhs = np.concatenate([-gradient, np.full(k, face_distance)])
    solution = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
    polished, multipliers = solution[: len(x)], solution[len(x) :]
    feasible = np.all(faces @ polished <= face_distance + 1e-9)
    assert feasible and np.all(multipliers >= -1e-9), "active set from SLSQP is not optimal"
    return polished


def all_face_normals(sides):
    angles = 2 * np.pi * np.arange(sides) / sides
    return np.column_stack([np.cos(angles), np.sin(angles)])
