"""Workspace and keep-out constraints in the MPC: the plan never crosses a tightened constraint."""

from dataclasses import replace
from statistics import NormalDist

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from cellbot.control import MpcConfig
from cellbot.control.constrained import ConstrainedController
from cellbot.control.constraints import KeepOutCircle, KeepOutPolygon, Workspace

from .fake_model import LAB_LIKE_GAIN, AffineModel, SteppingOutModel

CONFIG = MpcConfig(rig="testrig", dead_time_periods=0)
MODEL = AffineModel(LAB_LIKE_GAIN, offset=[0.5, -0.3])  # std 0.1 um/s everywhere

circles = st.lists(
    st.builds(KeepOutCircle, st.tuples(st.floats(-60, 60), st.floats(-60, 60)), st.floats(2, 25)),
    min_size=1,
    max_size=6,
)
squares = st.lists(st.tuples(st.floats(-60, 60), st.floats(-60, 60), st.floats(2, 15)), max_size=2)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(
    circles,
    squares,
    st.tuples(st.floats(-70, 70), st.floats(-70, 70)),
    st.tuples(st.floats(-120, 120), st.floats(-120, 120)),
    st.floats(0.5, 0.999),
    st.integers(1, 4),
    st.sampled_from(["gp_constant", "gp_tabulated"]),
)
@example(  # start inside a zone; the default mode solves several QPs a step
    [KeepOutCircle((0.0, 0.0), 2.0), KeepOutCircle((0.0, 12.0), 8.0)],
    [],
    (0.0, 0.0),
    (0.0, 13.0),
    0.5,
    1,
    "gp_tabulated",
)
def test_no_plan_crosses_a_tightened_constraint(zones, boxes, start, goal, probability, steps, mode):
    polygons = tuple(
        KeepOutPolygon(((x - h, y - h), (x + h, y - h), (x + h, y + h), (x - h, y + h))) for x, y, h in boxes
    )
    workspace = Workspace(
        (-100.0, -100.0, 100.0, 100.0), tuple(zones), polygons, robot_radius_um=3.0, probability=probability
    )
    controller = ConstrainedController(replace(CONFIG, mode=mode), MODEL, workspace)
    p = np.array(start)
    references = np.linspace(p, goal, CONFIG.horizon + 1)[1:]  # straight at the goal, through anything
    for _ in range(steps):
        result = controller.step(p, references)
        if not result.ok:
            assert result.command.is_field_off and "not solved" in result.reason
            return
        path = result.predicted_path_um
        stages, normals, bounds = controller._qp.rows  # every QP of a step answers to the same rows
        assert np.all(np.einsum("ij,ij->i", normals, path[stages]) <= bounds + 1e-6)
        sigma = CONFIG.dt_s * 0.1 * np.sqrt(np.arange(1, CONFIG.horizon + 1))
        assert np.all(controller._constrained.sigma_um >= sigma - 1e-12)  # the model's at least
        # the half-planes lie outside the zones, so the plan keeps the tightened clearance itself, at the
        # probability the step held them with (less than the workspace's only when that had no plan)
        z = NormalDist().inv_cdf(controller.held_probability)
        assert np.all(workspace.clearance_um(path) >= z * controller._constrained.sigma_um - 1e-6)
        p = p + CONFIG.dt_s * MODEL.velocity(result.command.control)


def test_an_obstacle_on_the_way_is_passed_and_an_unreachable_goal_turns_the_field_off():
    workspace = Workspace(circles=(KeepOutCircle((40.0, 0.0), 10.0),), robot_radius_um=3.0)
    controller = ConstrainedController(CONFIG, MODEL, workspace)
    p, goal, closest = np.array([0.0, 0.5]), np.array([80.0, 0.0]), np.inf
    for _ in range(150):
        result = controller.step(p, np.repeat(goal[None], CONFIG.horizon, axis=0))
        assert result.ok, result.reason
        p = p + CONFIG.dt_s * MODEL.velocity(result.command.control)
        closest = min(closest, float(workspace.clearance_um(p[None])[0]))
    assert closest > 0 and np.hypot(*(p - goal)) < 5.0
    # inside a keep-out zone already: nothing can keep the constraint, so the field goes off, with why
    trapped = ConstrainedController(CONFIG, MODEL, workspace)
    result = trapped.step(np.array([38.0, 0.0]), np.repeat(goal[None], CONFIG.horizon, axis=0))
    assert (
        result.command.is_field_off and "infeasible" in result.reason and "95 % probability" in result.reason
    )


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"probability": 1.0}, "probability"),
        ({"robot_radius_um": -1.0}, "robot_radius_um"),
        ({"bounds_um": (0.0, 0.0, 1.0, 1.0), "robot_radius_um": 2.0}, "room for the cellbot"),
        ({"circles": (KeepOutCircle((0.0, 0.0), -2.0),)}, "positive radius"),
        ({"polygons": (KeepOutPolygon(((0, 0), (2, 0), (1, 1), (2, 2), (0, 2))),)}, "not convex"),
    ],
)
def test_bad_workspaces_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Workspace(**kwargs)


def _drive_past(controller, plant_velocity, *, goal=(80.0, 0.0), steps=200, noise_um=0.0, seed=0):
    """Steps toward `goal` past the zone at (40, 0): field-off steps, rescued steps, closest clearance, end."""
    rng = np.random.default_rng(seed)
    p, goal = np.array([0.0, 0.5]), np.asarray(goal)
    off = rescued = 0
    closest = np.inf
    for _ in range(steps):
        result = controller.step(p, np.repeat(goal[None], controller.config.horizon, axis=0))
        off, rescued = off + (not result.ok), rescued + ("rescue" in result.status)
        p = (
            p
            + controller.config.dt_s * plant_velocity(result.command.control)
            + noise_um * rng.normal(size=2)
        )
        closest = min(closest, float(controller.workspace.clearance_um(p[None])[0]))
    return off, rescued, closest, p


def test_a_linearisation_that_sees_no_way_out_is_rescued_by_a_plan_the_model_says_keeps_the_zones():
    model = SteppingOutModel(LAB_LIKE_GAIN, stepout_hz=4.5, fall=3.0)
    workspace = Workspace(circles=(KeepOutCircle((40.0, 0.0), 10.0),), robot_radius_um=3.0)
    off, _, closest, end = _drive_past(ConstrainedController(CONFIG, model, workspace), model.velocity)
    assert off == 0 and closest > 0 and np.hypot(*(end - (80.0, 0.0))) < 5.0
    # the cheapest constant plan at the limit finds a way here too: without it, the rescue does
    rescuing = ConstrainedController(CONFIG, model, workspace)
    rescuing._cheapest_constant_plan = lambda p0, refs: None  # type: ignore[method-assign]
    off, rescued, closest, end = _drive_past(rescuing, model.velocity)
    assert off == 0 and rescued > 0 and closest > 0 and np.hypot(*(end - (80.0, 0.0))) < 5.0
    # without either the same run is held at the zone with the field off most of the time (the
    # refinement of every start at the frequency limit, which finds a way here too, left out as well)
    unrescued = ConstrainedController(CONFIG, model, workspace)
    unrescued._rescue_plan = lambda p0, refs: None  # type: ignore[method-assign]
    unrescued._saturated = lambda solution, behind: False  # type: ignore[method-assign]
    unrescued._cheapest_constant_plan = lambda p0, refs: None  # type: ignore[method-assign]
    off, _, _, end = _drive_past(unrescued, model.velocity)
    assert off > 100 and np.hypot(*(end - (80.0, 0.0))) > 20.0


def test_the_tube_widens_to_the_miss_the_run_measures_when_the_model_claims_less():
    """The model says 0.01 um a period; the plant misses by 0.4 um. The tube takes the measured miss, so
    the cellbot keeps off a zone its reference runs through, where the model's own tube lets it touch."""
    workspace = Workspace(circles=(KeepOutCircle((40.0, 0.0), 10.0),), robot_radius_um=3.0)
    measured = ConstrainedController(CONFIG, MODEL, workspace)
    _, _, closest, _ = _drive_past(measured, MODEL.velocity, noise_um=0.4, seed=3)
    assert 0.3 < measured.measured_step_std_um < 0.6
    assert closest > 0
    sigma = measured._constrained.sigma_um
    assert sigma[0] == pytest.approx(measured.measured_step_std_um)
    assert sigma[-1] == pytest.approx(measured.measured_step_std_um * np.sqrt(CONFIG.horizon))
    models_own = ConstrainedController(CONFIG, MODEL, workspace)
    models_own._learn_miss = lambda p0: None  # type: ignore[method-assign]
    _, _, closest, _ = _drive_past(models_own, MODEL.velocity, noise_um=0.4, seed=3)
    assert closest < 0


def test_the_commands_already_sent_widen_the_tube_by_their_periods():
    workspace = Workspace(circles=(KeepOutCircle((40.0, 0.0), 10.0),), robot_radius_um=3.0)
    controller = ConstrainedController(replace(CONFIG, dead_time_periods=2), MODEL, workspace)
    controller.step(np.array([0.0, 0.5]), np.repeat([[80.0, 0.0]], CONFIG.horizon, axis=0))
    step_std = CONFIG.dt_s * 0.1  # the model's, before any miss is measured
    expected = step_std * np.sqrt(2 + np.arange(1, CONFIG.horizon + 1))
    assert controller._constrained.sigma_um == pytest.approx(expected)


def test_with_no_plan_at_the_stated_probability_the_zones_are_held_with_less_before_the_field_goes_off():
    """A flow pushes the cellbot at a zone faster than the tightened problem allows for: turning the field
    off would let the flow carry it into the zone, so the plan that holds the zones with less is sent."""
    # rolls at most about 10 um/s, the flow pushes it 9 um/s at the zone below: it gets away 0.1 um a period
    model = AffineModel(np.diag([2.0, 2.0]), offset=[0.0, -9.0], std=5.0)  # 0.5 um a period
    workspace = Workspace(
        circles=(KeepOutCircle((0.0, -20.0), 10.0),), robot_radius_um=3.0, probability=0.999
    )
    controller = ConstrainedController(CONFIG, model, workspace)
    start = np.array([0.0, -6.0])  # 1 um clear; 99.9 % needs 1.5 um a period on, 75 % 0.3 um
    result = controller.step(start, np.repeat(start[None], CONFIG.horizon, axis=0))
    assert result.ok and "held with 75 %" in result.status and controller.relaxed_steps == 1
    assert controller.held_probability == 0.75
    stages, normals, bounds = controller._constrained.rows
    assert np.all(np.einsum("ij,ij->i", normals, result.predicted_path_um[stages]) <= bounds + 1e-6)
    strict = ConstrainedController(CONFIG, model, workspace)
    strict._relaxed_probabilities = []  # what the stated probability alone allows: the field off
    result = strict.step(start, np.repeat(start[None], CONFIG.horizon, axis=0))
    assert result.command.is_field_off and "99.9 % probability" in result.reason
