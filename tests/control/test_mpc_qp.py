"""The tracking QP against an independent solver (simulation + scipy SLSQP), to 1e-6."""

import numpy as np
import pytest

from cellbot.control import FrequencyDisk
from cellbot.control.tracking_qp import CondensedTrackingQP, SparseTrackingQP

from .fake_model import LAB_LIKE_GAIN
from .reference_solver import all_face_normals, solve_reference

FORMULATIONS = [CondensedTrackingQP, SparseTrackingQP]
Q_COUPLED = np.array([[1.0, 0.3], [0.3, 0.5]])
R = 0.01 * np.eye(2)


def _case(seed, horizon, scale_um):
    rng = np.random.default_rng(seed)
    gains = LAB_LIKE_GAIN + rng.normal(scale=2.0, size=(horizon, 2, 2))
    p0 = rng.normal(scale=scale_um, size=2)
    refs = rng.normal(scale=scale_um, size=(horizon, 2))
    offsets = rng.normal(scale=1.0, size=(horizon, 2))
    return gains, p0, refs, offsets


@pytest.mark.parametrize("qp_class", FORMULATIONS)
@pytest.mark.parametrize(
    "seed, horizon, scale_um",
    [(0, 4, 2.0), (1, 4, 200.0), (2, 7, 30.0), (3, 1, 50.0), (6, 4, 500.0), (7, 12, 100.0)],
)
def test_matches_independent_solver(qp_class, seed, horizon, scale_um):
    gains, p0, refs, offsets = _case(seed, horizon, scale_um)
    disk = FrequencyDisk(5.0, 16)
    qp = qp_class(gains, 0.1, Q_COUPLED, R, 0.85, disk)
    solution = qp.solve(p0, offsets, refs)
    expected = solve_reference(
        p0, refs, gains, offsets, 0.1, Q_COUPLED, R, 0.85, all_face_normals(16), disk.face_distance_hz
    )
    assert solution.solved
    np.testing.assert_allclose(solution.controls, expected, atol=1e-6)


def test_cases_cover_both_active_and_inactive_limits():
    """The cases above must exercise the polygon, else the constrained comparison proves nothing."""
    norms = []
    for seed, horizon, scale in [(0, 4, 2.0), (1, 4, 200.0)]:
        gains, p0, refs, offsets = _case(seed, horizon, scale)
        qp = CondensedTrackingQP(gains, 0.1, Q_COUPLED, R, 0.85, FrequencyDisk(5.0, 16))
        norms.append(np.hypot(*qp.solve(p0, offsets, refs).controls.T).max())
    assert (
        norms[0] < 0.9 * 5.0 * np.cos(np.pi / 16)
        and 5.0 * np.cos(np.pi / 16) - 1e-6 <= norms[1] <= 5.0 + 1e-9
    )


@pytest.mark.parametrize("qp_class", FORMULATIONS)
def test_predicted_path_is_the_simulated_dynamics(qp_class):
    gains, p0, refs, offsets = _case(4, 5, 80.0)
    solution = qp_class(gains, 0.1, Q_COUPLED, R, 0.85, FrequencyDisk(5.0, 16)).solve(p0, offsets, refs)
    path = [p0]
    for gain, offset, u in zip(gains, offsets, solution.controls):
        path.append(path[-1] + 0.1 * gain @ u + offset)
    np.testing.assert_allclose(solution.path_um, path[1:], atol=1e-6)


@pytest.mark.parametrize("qp_class", FORMULATIONS)
def test_set_gains_swaps_the_dynamics(qp_class):
    gains, p0, refs, offsets = _case(5, 4, 100.0)
    qp = qp_class(np.repeat(np.eye(2)[None], 4, axis=0), 0.1, Q_COUPLED, R, 0.85, FrequencyDisk(5.0, 16))
    qp.solve(p0, offsets, refs)
    qp.set_gains(gains)
    fresh = qp_class(gains, 0.1, Q_COUPLED, R, 0.85, FrequencyDisk(5.0, 16))
    np.testing.assert_allclose(
        qp.solve(p0, offsets, refs).controls, fresh.solve(p0, offsets, refs).controls, atol=1e-7
    )


def test_diagonal_target_is_limited_by_the_disk_not_a_box():
    """A box would allow |u| = sqrt(2) f_max towards a far diagonal target; the disk does not."""
    qp = CondensedTrackingQP(
        np.repeat(10 * np.eye(2)[None], 4, axis=0), 0.1, np.eye(2), R, 0.85, FrequencyDisk(5.0, 16)
    )
    controls = qp.solve(np.zeros(2), np.zeros((4, 2)), np.full((4, 2), 1e4)).controls
    norms = np.hypot(*controls.T)
    assert np.all(norms <= 5.0 + 1e-9) and np.all(norms >= 0.97 * 5.0)
    np.testing.assert_allclose(controls[:, 0], controls[:, 1], atol=1e-6)


def test_polygon_is_inscribed_in_the_disk():
    disk = FrequencyDisk(3.0, 12)
    angles = np.linspace(0, 2 * np.pi, 3601)
    on_circle = 3.0 * np.column_stack([np.cos(angles), np.sin(angles)])
    vertices = 3.0 * np.column_stack(
        [np.cos(np.pi * (2 * np.arange(12) + 1) / 12), np.sin(np.pi * (2 * np.arange(12) + 1) / 12)]
    )
    assert np.all(disk.contains(vertices, slack_hz=1e-12))
    assert np.all(disk.contains(on_circle * np.cos(np.pi / 12), slack_hz=1e-12))
    assert not np.any(disk.contains(on_circle * 1.0001))


@pytest.mark.parametrize("qp_class", FORMULATIONS)
def test_a_solution_keeps_its_values_after_the_next_solve(qp_class):
    """The controller compares several solutions of one step, so a solution must not alias the solver's buffer."""
    gains, p0, refs, offsets = _case(0, 4, 30.0)
    qp = qp_class(gains, 0.1, Q_COUPLED, R, 0.85, FrequencyDisk(5.0, 16))
    first = qp.solve(p0, offsets, refs)
    kept, kept_path = first.controls.copy(), first.path_um.copy()
    qp.solve(-p0, -offsets, -refs)
    np.testing.assert_array_equal(first.controls, kept)
    np.testing.assert_array_equal(first.path_um, kept_path)


def test_condensed_terms_are_the_solved_problem():
    """linear_term, hessian and predicted_path (which other solvers are run on) describe the problem solve
    solves: away from the polygon, the controls are the unconstrained optimum -P^-1 c."""
    gains, p0, refs, offsets = _case(0, 4, 2.0)
    qp = CondensedTrackingQP(gains, 0.1, Q_COUPLED, R, 0.85, FrequencyDisk(5.0, 16))
    solution = qp.solve(p0, offsets, refs)
    unconstrained = -np.linalg.solve(qp.hessian, qp.linear_term(p0, offsets, refs))
    np.testing.assert_allclose(solution.controls.ravel(), unconstrained, atol=1e-6)
    np.testing.assert_allclose(qp.predicted_path(p0, offsets, unconstrained), solution.path_um, atol=1e-6)
