"""Workspace and keep-out constraints in the MPC: the plan never crosses a tightened constraint."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from cellbot.control import MpcConfig
from cellbot.control.constrained import ConstrainedController
from cellbot.control.constraints import KeepOutCircle, KeepOutPolygon, Workspace

from .fake_model import LAB_LIKE_GAIN, AffineModel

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
        # the half-planes lie outside the zones, so the plan keeps the tightened clearance itself
        assert np.all(workspace.clearance_um(path) >= workspace.z * sigma - 1e-6)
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
