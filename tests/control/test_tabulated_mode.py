"""gp_tabulated: the disturbance along the horizon from a table of the model's mean and Jacobian."""

from dataclasses import replace

import numpy as np
import pytest

from cellbot.control import MpcConfig, MpcController
from cellbot.control.disturbance_table import DisturbanceTable
from cellbot.control.references import circle

from .fake_model import (
    LAB_LIKE_GAIN,
    STRONG_FLOW_LIKE,
    AffineModel,
    HeadingBiasModel,
    SlippingHeadingBiasModel,
)
from .test_mpc_controller import OFFSET, REFS, SLOPE, _expected, diagonal_error, line_error


def _bumps(u):
    """A GP-like mean: a few RBF bumps of length 0.3 f_max (f_max = 5 Hz), a few um/s high."""
    centres = np.array([[1.0, 2.0], [-2.5, 0.5], [0.5, -3.0]])
    heights = np.array([[3.0, -2.0], [-4.0, 1.0], [2.0, 2.5]])
    weight = np.exp(-((u[:, None, :] - centres) ** 2).sum(-1) / (2 * 1.5**2))
    return weight @ heights


def _bumps_jacobian(u):
    centres = np.array([[1.0, 2.0], [-2.5, 0.5], [0.5, -3.0]])
    heights = np.array([[3.0, -2.0], [-4.0, 1.0], [2.0, 2.5]])
    weight = np.exp(-((u[:, None, :] - centres) ** 2).sum(-1) / (2 * 1.5**2))
    slope = -(u[:, None, :] - centres) / 1.5**2  # (n, bumps, j)
    return np.einsum("nb,bi,nbj->nij", weight, heights, slope)


def test_table_is_exact_for_an_affine_disturbance():
    table = DisturbanceTable(lambda u: u @ SLOPE.T + OFFSET, 5.0, points=9)
    u = np.random.default_rng(0).uniform(-5, 5, (50, 2))
    mean, jacobian = table.mean_and_jacobian(u)
    np.testing.assert_allclose(mean, u @ SLOPE.T + OFFSET, atol=1e-9)
    np.testing.assert_allclose(jacobian, np.broadcast_to(SLOPE, (50, 2, 2)), atol=1e-9)


def test_table_follows_a_smooth_mean_closely():
    table = DisturbanceTable(_bumps, 5.0)
    u = np.random.default_rng(1).uniform(-5, 5, (400, 2))
    mean, jacobian = table.mean_and_jacobian(u)
    assert np.abs(mean - _bumps(u)).max() < 0.01 * np.abs(_bumps(u)).max()
    assert np.abs(jacobian - _bumps_jacobian(u)).max() < 0.03 * np.abs(_bumps_jacobian(u)).max()


def test_table_holds_its_edge_value_outside_the_square():
    table = DisturbanceTable(_bumps, 5.0)
    np.testing.assert_allclose(table.mean(np.array([[9.0, -7.0]])), table.mean(np.array([[5.0, -5.0]])))


def test_table_needs_three_points_per_axis():
    with pytest.raises(ValueError, match="at least 3"):
        DisturbanceTable(_bumps, 5.0, points=2)


@pytest.mark.parametrize("formulation", ["condensed", "sparse"])
def test_tabulated_solves_the_true_problem_for_an_affine_disturbance(formulation):
    model = AffineModel(LAB_LIKE_GAIN, SLOPE, OFFSET)
    controller = MpcController(MpcConfig(rig="testrig", mode="gp_tabulated", formulation=formulation), model)
    p0 = np.array([27.0, 9.0])  # not behind (see the next test but one): the previous plan and one start
    result = controller.step(p0, REFS)
    expected = _expected(p0, [LAB_LIKE_GAIN + SLOPE] * 4, np.tile(OFFSET, (4, 1)), REFS)
    assert result.ok and result.qp_solves <= 2 * controller.config.sequential_iterations
    np.testing.assert_allclose(result.planned_controls, expected, atol=1e-6)


def test_the_model_is_asked_once_and_again_only_when_its_revision_changes():
    model = AffineModel(LAB_LIKE_GAIN, SLOPE, OFFSET)
    controller = MpcController(MpcConfig(rig="testrig", mode="gp_tabulated"), model)
    for _ in range(3):
        controller.step(np.zeros(2), REFS)
    assert len(model.calls) == 1  # the whole grid in one call, at the first step
    model.offset = np.zeros(2)  # an online update, announced
    model.revision = 1
    result = controller.step(np.zeros(2), REFS)
    assert len(model.calls) == 2
    expected = _expected(np.zeros(2), [LAB_LIKE_GAIN + SLOPE] * 4, np.zeros((4, 2)), REFS)
    np.testing.assert_allclose(result.planned_controls, expected, atol=1e-6)


def test_tabulated_tracks_as_well_as_the_exact_along_horizon_mode():
    errors = {}
    for mode in ("gp_along_horizon", "gp_tabulated"):
        model = AffineModel(LAB_LIKE_GAIN, SLOPE, OFFSET)
        controller = MpcController(MpcConfig(rig="testrig", mode=mode), model)
        path = circle(40.0, 15.0)
        p, errors[mode] = path.position(0.0), []
        for k in range(120):
            result = controller.step(p, path.horizon(k * 0.1, 0.1, 4))
            p = p + 0.1 * model.velocity(result.command.control)
            errors[mode].append(np.hypot(*(p - path.position((k + 1) * 0.1))))
    assert np.mean(errors["gp_tabulated"][20:]) < 0.5
    np.testing.assert_allclose(errors["gp_tabulated"], errors["gp_along_horizon"], atol=1e-3)


def test_tabulated_escapes_a_poor_local_linearisation():
    """The strong_flow-like plant along -135 degrees (see test_mpc_controller): only alternating two
    headings keeps up, which the start plans find."""
    assert line_error(MpcConfig(rig="testrig", mode="gp_tabulated")) < 1.5


def test_at_the_limit_of_a_model_that_steps_out_tabulated_refines_every_start():
    """The strong_flow-like plant whose rolling falls above 4.2 Hz, along -135 degrees at 10 um/s: at the
    limit the previous plan and one start settle where pushing harder is slower, and the cellbot runs
    away (75 um); every start refined there tracks as the along-horizon mode does. The step-out is read
    off the table (no model call of its own)."""
    model = SlippingHeadingBiasModel(4.2, 2.0, **STRONG_FLOW_LIKE)

    def mean_error(controller):
        return diagonal_error(controller, model, 10.0, 150)

    config = MpcConfig(rig="testrig", mode="gp_tabulated")
    tabulated = MpcController(config, model)
    assert mean_error(tabulated) < 0.05
    assert tabulated.step_out_hz == pytest.approx(4.2, abs=0.15)
    assert mean_error(MpcController(replace(config, mode="gp_along_horizon"), model)) < 0.05
    one_start = MpcController(config, model)
    one_start._saturated = lambda solution, behind: False  # type: ignore[method-assign]
    assert mean_error(one_start) > 10.0


def test_without_a_step_out_the_limit_is_where_the_cellbot_is_fastest_and_one_start_serves():
    """The strong_flow-like plant itself: its speed rises to f_max, so no step-out, and a reference that runs
    away faster than the plant can follow puts the plan at the limit without extra QPs while the bot is not
    behind by more than twice what the reference travels over the horizon. Farther behind, every start is refined
    (on a drawn scenario's model a single linearisation kept a heading that fell further behind: 1.9-10.5
    um mean error at six seeds, 1.5-1.9 so refined; see test_tabulated_campaign_case)."""
    controller = MpcController(
        MpcConfig(rig="testrig", mode="gp_tabulated"), HeadingBiasModel(**STRONG_FLOW_LIKE)
    )
    running = np.array([[-3.0, -3.0], [-6.0, -6.0], [-9.0, -9.0], [-12.0, -12.0]])  # 42 um/s
    result = controller.step(np.zeros(2), running)
    assert controller.step_out_hz is None
    assert np.hypot(*result.planned_controls[0]) >= 0.98 * controller.disk.face_distance_hz
    assert result.ok and result.qp_solves <= 2 * controller.config.sequential_iterations
    controller.reset()
    behind = controller.step(np.zeros(2), np.array([[-30.0, -30.0]] * 4))
    assert behind.ok and behind.qp_solves > 2 * controller.config.sequential_iterations
