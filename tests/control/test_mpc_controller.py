"""The controller: disturbance modes against the independent solver, command output, closed loop."""

import math
from dataclasses import replace

import numpy as np
import pytest

from cellbot import protocol
from cellbot.control import MpcConfig, MpcController
from cellbot.control.references import circle, line

from .fake_model import LAB_LIKE_GAIN, STRONG_FLOW_LIKE, AffineModel, HeadingBiasModel
from .reference_solver import all_face_normals, solve_reference

SLOPE = np.array([[1.5, -0.8], [0.6, 2.0]])  # disturbance grows with the command
OFFSET = np.array([4.0, -3.0])  # drift, um/s
REFS = np.array([[30.0, 10.0], [34.0, 12.0], [38.0, 14.0], [42.0, 16.0]])


def _controller(mode, formulation="condensed", **model_kwargs):
    model = AffineModel(LAB_LIKE_GAIN, SLOPE, OFFSET, **model_kwargs)
    return MpcController(MpcConfig(rig="testrig", mode=mode, formulation=formulation), model), model


def _expected(p0, gains, velocity, refs):
    return solve_reference(
        p0,
        refs,
        gains,
        0.1 * velocity,
        0.1,
        np.eye(2),
        0.01 * np.eye(2),
        0.85,
        all_face_normals(16),
        5.0 * np.cos(np.pi / 16),
    )


@pytest.mark.parametrize("formulation", ["condensed", "sparse"])
def test_none_mode_ignores_the_disturbance(formulation):
    controller, model = _controller("none", formulation)
    result = controller.step(np.zeros(2), REFS)
    expected = _expected(np.zeros(2), [LAB_LIKE_GAIN] * 4, np.zeros((4, 2)), REFS)
    assert result.ok and not model.calls
    np.testing.assert_allclose(result.planned_controls, expected, atol=1e-6)


@pytest.mark.parametrize("formulation", ["condensed", "sparse"])
def test_gp_constant_holds_the_disturbance_at_the_expected_current_command(formulation):
    """The paper's GP mean "at the current command": before the solve, the best guess of the
    command about to be applied is the previous plan's control for now (its second entry)."""
    controller, model = _controller("gp_constant", formulation)
    first = controller.step(np.zeros(2), REFS)
    second = controller.step(np.array([1.0, 2.0]), REFS)
    np.testing.assert_array_equal(model.calls[0], [[0.0, 0.0]])  # nothing applied or planned yet
    expected_now = first.planned_controls[1]
    np.testing.assert_allclose(model.calls[1], [expected_now])  # one model call per step
    held = np.tile(model.velocity(expected_now) - LAB_LIKE_GAIN @ expected_now, (4, 1))
    expected = _expected(np.array([1.0, 2.0]), [LAB_LIKE_GAIN] * 4, held, REFS)
    np.testing.assert_allclose(second.planned_controls, expected, atol=1e-6)
    np.testing.assert_allclose(second.disturbance_velocity, held, atol=1e-6)


@pytest.mark.parametrize("formulation", ["condensed", "sparse"])
def test_gp_along_horizon_solves_the_true_problem_for_an_affine_disturbance(formulation):
    """An affine disturbance is linearised exactly, so the sequential QPs reach the true optimum
    (from the previous plan and from every start plan: 2 or 3 QPs each)."""
    controller, _ = _controller("gp_along_horizon", formulation)
    result = controller.step(np.zeros(2), REFS)
    expected = _expected(np.zeros(2), [LAB_LIKE_GAIN + SLOPE] * 4, np.tile(OFFSET, (4, 1)), REFS)
    plans = 1 + controller.config.linearisation_starts
    assert result.ok and 2 * plans <= result.qp_solves <= 3 * plans
    np.testing.assert_allclose(result.planned_controls, expected, atol=1e-6)


def test_gp_along_horizon_batches_one_model_call_per_round_of_qps():
    """Each round linearises every plan still moving in one call (value and two probes per control),
    and one more call scores the solutions."""
    controller, model = _controller("gp_along_horizon")
    result = controller.step(np.zeros(2), REFS)
    plans = 1 + controller.config.linearisation_starts
    assert model.calls[0].shape == (3 * plans * 4, 2)
    assert 3 <= len(model.calls) <= controller.config.sequential_iterations + 1
    assert model.calls[-1].shape == (plans * 4, 2) and result.qp_solves >= plans


def test_command_is_the_first_control_as_frequency_and_heading():
    controller, _ = _controller("gp_constant")
    result = controller.step(np.zeros(2), REFS)
    u0 = result.planned_controls[0]
    assert result.command.frequency_hz == pytest.approx(np.hypot(*u0))
    assert result.command.heading_rad == pytest.approx(np.arctan2(u0[1], u0[0]))
    packet = protocol.decode_frame(protocol.encode(result.command.to_message(), seq=1)[1:-1])
    assert isinstance(packet.message, protocol.SetRolling)
    assert packet.message.frequency_hz == pytest.approx(result.command.frequency_hz, rel=1e-6)
    assert packet.message.amplitude == 1.0


def test_predicted_path_follows_the_model():
    controller, model = _controller("gp_along_horizon")
    result = controller.step(np.array([5.0, -5.0]), REFS)
    p, path = np.array([5.0, -5.0]), []
    for u in result.planned_controls:
        p = p + 0.1 * model.velocity(u)
        path.append(p)
    np.testing.assert_allclose(result.predicted_path_um, path, atol=1e-5)


def _closed_loop_error(mode):
    """Track a circle in lockstep with a plant the model describes exactly; mean error in um."""
    controller, model = _controller(mode)
    path = circle(40.0, 15.0)
    p, errors = np.zeros(2) + path.position(0.0), []
    for k in range(120):
        result = controller.step(p, path.horizon(k * 0.1, 0.1, 4))
        p = p + 0.1 * model.velocity(result.command.control)
        errors.append(np.hypot(*(p - path.position((k + 1) * 0.1))))
    return np.mean(errors[20:])


def test_modelled_disturbance_improves_closed_loop_tracking():
    none, constant, along = (_closed_loop_error(m) for m in ("none", "gp_constant", "gp_along_horizon"))
    assert along < constant < none
    assert along < 0.5  # the model is exact: only the horizon's discretisation remains


def line_error(config: MpcConfig) -> float:
    """Mean error (um) tracking 15 um/s along -135 degrees, where the strong_flow-like plant is slowest,
    with a plant the model describes exactly."""
    model = HeadingBiasModel(**STRONG_FLOW_LIKE)
    return diagonal_error(MpcController(config, model), model, 15.0, 100)


def diagonal_error(controller: MpcController, plant, speed_um_s: float, steps: int) -> float:
    """Mean error (um) of `controller` on `plant` (exactly as its model says) along -135 degrees."""
    path = line([0.0, 0.0], [-110.0, -110.0], speed_um_s)
    p, errors = path.position(0.0), []
    for k in range(steps):
        result = controller.step(p, path.horizon(k * 0.1, 0.1, 4))
        assert result.ok
        p = p + 0.1 * plant.velocity(result.command.control)
        errors.append(np.hypot(*(p - path.position((k + 1) * 0.1))))
    return np.mean(errors)


def test_gp_along_horizon_escapes_a_poor_local_linearisation():
    """No steady command moves this plant at 15 um/s along -135 degrees, alternating two headings
    does. Linearised only at its previous plan the MPC settles on one heading and falls behind;
    the start plans find the alternation."""
    along = MpcConfig(rig="testrig", mode="gp_along_horizon")
    assert line_error(along) < 1.5
    assert line_error(replace(along, linearisation_starts=0)) > 4.0  # the previous plan alone (the old way)


def test_start_plans_never_lose_to_the_previous_plan():
    """The previous plan's solution is one of the candidates and wins ties, so the chosen plan costs
    no more under the model than the previous plan alone would."""
    model = HeadingBiasModel(**STRONG_FLOW_LIKE)
    alone = MpcController(MpcConfig(rig="testrig", mode="gp_along_horizon", linearisation_starts=0), model)
    multi = MpcController(MpcConfig(rig="testrig", mode="gp_along_horizon"), model)
    refs = np.array([[-1.1, -1.1], [-2.2, -2.2], [-3.3, -3.3], [-4.4, -4.4]])
    for controller in (alone, multi):
        result = controller.step(np.zeros(2), refs)
        controller.cost = controller._model_costs(np.zeros(2), refs, result.planned_controls[None])[0]
    assert multi.cost <= alone.cost + 1e-9


def _dead_time_error(dead_time_periods):
    """Mean error (um) on a circle when the plant moves with the command sent one period earlier."""
    model = AffineModel(LAB_LIKE_GAIN, SLOPE, OFFSET)
    model.lag_s = 0.1
    config = MpcConfig(rig="testrig", mode="gp_along_horizon", dead_time_periods=dead_time_periods)
    controller = MpcController(config, model)
    path = circle(40.0, 15.0)
    p, sent, errors = path.position(0.0), np.zeros(2), []
    for k in range(120):
        result = controller.step(p, path.horizon(k * 0.1, 0.1, 4))
        p, sent = p + 0.1 * model.velocity(sent), result.command.control
        errors.append(np.hypot(*(p - path.position((k + 1) * 0.1))))
    return controller.dead_time_periods, np.mean(errors[20:])


def test_dead_time_from_the_models_lag_is_compensated():
    """Planned as if the command moved the bot at once, a one-period dead time makes the MPC
    overshoot and oscillate; starting the plan where the sent command leaves the bot does not."""
    periods, compensated = _dead_time_error(None)
    _, ignored = _dead_time_error(0)
    assert periods == 1
    assert compensated < 0.5 and ignored > 3 * compensated


def test_plan_starts_where_the_commands_already_sent_leave_the_bot():
    model = AffineModel(LAB_LIKE_GAIN, SLOPE, OFFSET)
    controller = MpcController(MpcConfig(rig="testrig", mode="gp_constant", dead_time_periods=2), model)
    first = controller.step(np.zeros(2), REFS)
    second = controller.step(np.zeros(2), REFS)
    u0, u1 = first.planned_controls[0], second.planned_controls[0]
    third = controller.step(np.zeros(2), REFS)
    start = 0.1 * (model.velocity(u0) + model.velocity(u1))
    # the first predicted position is one period after the pending commands, under the plan's first control
    velocity = LAB_LIKE_GAIN @ third.planned_controls[0] + third.disturbance_velocity[0]
    np.testing.assert_allclose(third.predicted_path_um[0], start + 0.1 * velocity, atol=1e-6)


@pytest.mark.parametrize(
    "lag_s, lead, pending, oldest_share",
    [
        (0.0, 0.0, 0, None),
        (0.025, 0.25, 1, 0.25),
        (0.04999999999999982, 0.5, 1, 0.5),
        (0.1000000000000002, 1.0, 1, 1.0),
        (0.14, 1.4, 2, 0.4),
        (0.15, 1.5, 2, 0.5),
        (9.0, 3.0, 3, 1.0),
    ],
)
def test_dead_time_is_the_models_lag_in_periods_a_fraction_included(lag_s, lead, pending, oldest_share):
    """A lag of 1.4 periods leaves two commands pending, the oldest moving the bot for 40 % of the coming
    period; a lag found on the quarter-period grid counts to a millionth of a period (0.1000...02 s is one
    period, not a second command pending for 2e-15 of it); at most horizon - 1 periods."""
    model = AffineModel(LAB_LIKE_GAIN, SLOPE, OFFSET)
    model.lag_s = lag_s
    controller = MpcController(MpcConfig(rig="testrig", mode="gp_constant"), model)
    assert controller.lead_periods == pytest.approx(lead)
    assert controller.dead_time_periods == pending
    if pending:
        assert controller.pending_shares[0] == pytest.approx(oldest_share)
        np.testing.assert_array_equal(controller.pending_shares[1:], 1.0)


def _fractional_lag_error(lag_periods: float, dead_time_periods: int | None) -> float:
    """Mean error (um) on a circle when the plant answers lag_periods late: over a period the command sent
    ceil(lag) periods back moves the bot for the lag's fraction of it, the next one for the rest."""
    model = AffineModel(LAB_LIKE_GAIN, SLOPE, OFFSET)
    model.lag_s = 0.1 * lag_periods
    config = MpcConfig(rig="testrig", mode="gp_along_horizon", dead_time_periods=dead_time_periods)
    controller = MpcController(config, model)
    late = math.ceil(lag_periods)
    oldest = 1.0 - (late - lag_periods)
    path = circle(40.0, 15.0)
    p, sent, errors = path.position(0.0), [np.zeros(2)] * (late + 1), []
    for k in range(150):
        result = controller.step(p, path.horizon(k * 0.1, 0.1, 4))
        sent = [*sent[1:], result.command.control]  # the last entry: the command sent now
        p = p + 0.1 * (oldest * model.velocity(sent[0]) + (1 - oldest) * model.velocity(sent[1]))
        errors.append(np.hypot(*(p - path.position((k + 1) * 0.1))))
    return float(np.mean(errors[30:]))


def test_a_lag_between_whole_periods_is_compensated_better_than_by_either_whole_number():
    """A plant 1.5 periods late: the plan that takes the half period tracks better than one rounded either
    way (the dead time this controller had before counted whole periods only)."""
    fractional = _fractional_lag_error(1.5, None)
    one, two = _fractional_lag_error(1.5, 1), _fractional_lag_error(1.5, 2)
    assert fractional < 0.5 * min(one, two)


def test_the_reference_is_taken_where_the_plan_will_be_lead_periods_on():
    """With 1.5 periods of lag the plan's first position is 2.5 periods on: halfway between r_2 and r_3;
    its last, past r_N, on r_N's last step extrapolated."""
    model = AffineModel(LAB_LIKE_GAIN, SLOPE, OFFSET)
    model.lag_s = 0.15
    controller = MpcController(MpcConfig(rig="testrig", mode="gp_constant"), model)
    refs = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 1.0], [4.0, 1.0]])
    _, later = controller._after_dead_time(np.zeros(2), refs)
    np.testing.assert_allclose(later, [[2.5, 0.5], [3.5, 1.0], [4.5, 1.0], [5.5, 1.0]])


def test_a_period_without_a_position_coasts_on_the_last_plan_for_at_most_horizon_minus_one_periods():
    controller, _ = _controller("gp_tabulated")
    assert controller.coast().command.is_field_off  # no plan yet: nothing to follow
    controller.reset()
    result = controller.step(np.array([0.0, 0.0]), REFS)
    plan = result.planned_controls
    for k in range(1, controller.config.horizon):
        coasted = controller.coast()
        assert coasted.ok and np.allclose(coasted.command.control, plan[k], atol=1e-6)
    ended = controller.coast()
    assert ended.command.is_field_off and "no plan left" in ended.reason
    # a step with a position starts the count again
    assert controller.step(np.array([0.0, 0.0]), REFS).ok and controller.coast().ok
