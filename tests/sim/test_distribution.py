"""The scenario distribution: every draw is a valid scenario, feasible at its path speed, and fixed by its seed."""

import numpy as np
import pytest
from scipy.optimize import linprog

from cellbot.sim import scenario as sc
from cellbot.sim.distribution import DEFAULT_DISTRIBUTION, ScenarioDistribution, top_speeds
from cellbot.sim.physics.motion import RollingMotion

F_MAX_HZ = 5.0
DRAWS = 24


@pytest.fixture(scope="module")
def draws():
    distribution = ScenarioDistribution.load()
    return [distribution.draw(7, i, F_MAX_HZ) for i in range(DRAWS)]


def test_every_draw_is_a_valid_scenario_that_round_trips(draws):
    for draw in draws:
        assert sc.loads(draw.scenario.to_toml()) == draw.scenario


def test_every_draw_stays_in_the_documented_ranges(draws):
    for draw in draws:
        p, cam, rig = draw.scenario.physics, draw.scenario.camera, draw.scenario.rig
        assert 0.6 - 1e-9 <= p.gain_x / p.gain_y <= 1.6 + 1e-9
        assert 2.0 <= p.rolling_um_per_cycle <= 8.0 and 5.0 <= p.stepout_hz_at_full_field <= 15.0
        assert (
            p.heading_bias_harmonic in (1, 2, 3)
            and p.heading_bias_um_per_cycle <= 0.5 * p.rolling_um_per_cycle
        )
        top = p.rolling_um_per_cycle * F_MAX_HZ * min(p.gain_x, p.gain_y)
        assert np.hypot(p.flow_x_um_s, p.flow_y_um_s) <= 0.4 * top + 1e-9
        assert 0.0 <= p.latency_s <= 0.25 and 0.1 <= p.diffusion_um2_s <= 1.0
        assert 0.0 <= rig.coil_time_constant_s <= 0.02 and 0.0 <= cam.drop_probability <= 0.1


def test_every_draw_reaches_its_path_speed_in_every_direction(draws):
    """Checked apart from the sampler's hull: a mix of commands with velocity = speed * d exists (an LP)."""
    for draw in draws[:8]:
        motion = RollingMotion(draw.scenario.physics)
        heading, frequency = np.meshgrid(
            np.linspace(0, 2 * np.pi, 72, endpoint=False), np.linspace(0, F_MAX_HZ, 6)
        )
        tau = draw.scenario.rig.coil_time_constant_s
        magnitude = 1 / np.sqrt(1 + (2 * np.pi * frequency.ravel() * tau) ** 2)
        velocity = motion.velocity(heading.ravel(), frequency.ravel(), magnitude)
        for angle in np.linspace(0, 2 * np.pi, 12, endpoint=False):
            target = draw.path_speed_um_s * np.array([np.cos(angle), np.sin(angle)])
            mix = linprog(
                np.zeros(len(velocity)),
                A_eq=np.vstack([velocity.T, np.ones(len(velocity))]),
                b_eq=[*target, 1.0],
                bounds=(0, None),
            )
            assert mix.status == 0, (draw.index, angle)
        assert draw.path_speed_um_s >= 2.0
        assert draw.path_size_um == pytest.approx(draw.path_speed_um_s * 42.0 / 5.244115)


def test_draws_are_fixed_by_seed_and_index_alone(draws):
    distribution = ScenarioDistribution.load()
    assert distribution.draw(7, 5, F_MAX_HZ) == draws[5]
    assert distribution.draw(8, 5, F_MAX_HZ).scenario != draws[5].scenario
    assert len({d.scenario.seed for d in draws}) == DRAWS


def test_a_flow_the_bot_cannot_beat_has_no_top_speed():
    scenario = sc.Scenario(physics=sc.PhysicsParams(flow_x_um_s=500.0))
    assert top_speeds(scenario, F_MAX_HZ).min() == 0.0


def test_the_distribution_file_is_not_a_shipped_scenario_and_errors_say_what_to_fix(tmp_path):
    assert "distribution" not in sc.shipped()
    assert DEFAULT_DISTRIBUTION.exists()
    bad = tmp_path / "d.toml"
    bad.write_text(
        "version = 1\n[physics]\ngain_q = { uniform = [0, 1] }\n[path]\nspeed_fraction = 0.6\n"
        "lap_s = 42.0\nmin_speed_um_s = 2.0\n"
    )
    with pytest.raises(sc.ScenarioError, match="gain_q is not a scenario parameter"):
        ScenarioDistribution.load(bad)
    bad.write_text("version = 1\n[physics]\nlatency_s = { normal = [0, 1] }\n")
    with pytest.raises(sc.ScenarioError, match="give one of"):
        ScenarioDistribution.load(bad)


def test_obstacle_fields_are_fixed_by_their_seed_and_valid():
    distribution = ScenarioDistribution.load()
    spec = distribution.obstacle_field_spec
    start = np.array([3.0, -2.0])
    for run in range(12):
        field = distribution.obstacle_field(7, 2, run, start, lambda f: True)
        assert field == distribution.obstacle_field(7, 2, run, start, lambda f: True)
        circles = np.array(field.circles)
        goal = np.array(field.goal_um)
        assert 5 <= len(circles) <= 15 and 150.0 <= np.hypot(*(goal - start)) <= 220.0
        assert np.all((4.0 <= circles[:, 2]) & (circles[:, 2] <= 12.0))
        for end in (start, goal):
            assert np.all(np.hypot(*(circles[:, :2] - end).T) - circles[:, 2] >= spec["free_um"])
        gaps = (
            np.hypot(*(circles[:, None, :2] - circles[None, :, :2]).T)
            - circles[:, None, 2]
            - circles[None, :, 2]
        )
        assert np.all(gaps[~np.eye(len(circles), dtype=bool)] > 0)  # no two overlap
        along = (circles[:, :2] - start) @ (goal - start) / np.hypot(*(goal - start))
        assert np.all(along > 0) and np.all(along < np.hypot(*(goal - start)))  # between start and goal
    assert distribution.obstacle_field(7, 2, 0, start, lambda f: True) != distribution.obstacle_field(
        7, 2, 1, start, lambda f: True
    )


def test_a_field_that_cannot_be_crossed_is_drawn_again():
    distribution = ScenarioDistribution.load()
    first = distribution.obstacle_field(7, 2, 0, (0.0, 0.0), lambda f: True)
    seen = []
    field = distribution.obstacle_field(7, 2, 0, (0.0, 0.0), lambda f: seen.append(f) or len(seen) > 1)
    assert seen[0] == first and field == seen[1] != first
    with pytest.raises(sc.ScenarioError, match="could not be crossed"):
        distribution.obstacle_field(7, 2, 0, (0.0, 0.0), lambda f: False)


@pytest.mark.parametrize(
    "field, match",
    [
        ({"count": {"integers": [5, 15]}}, "needs exactly"),
        (
            {
                "count": {"uniform": [5.0, 15.0]},
                "radius_um": {"uniform": [4.0, 12.0]},
                "goal_distance_um": {"uniform": [150.0, 220.0]},
                "corridor_um": 40.0,
                "free_um": 15.0,
            },
            "count: give",
        ),
        (
            {
                "count": {"integers": [5, 15]},
                "radius_um": {"uniform": [4.0, 12.0]},
                "goal_distance_um": {"uniform": [150.0, 220.0]},
                "corridor_um": -1.0,
                "free_um": 15.0,
            },
            "corridor_um",
        ),
    ],
)
def test_a_bad_obstacle_field_section_is_a_one_line_error(field, match):
    table = {"version": 1, "path": {"speed_fraction": 0.6, "lap_s": 42.0, "min_speed_um_s": 2.0}}
    with pytest.raises(sc.ScenarioError, match=match) as error:
        ScenarioDistribution.from_dict({**table, "obstacle_field": field}, "d.toml")
    assert "\n" not in str(error.value) and "d.toml: [obstacle_field]" in str(error.value)
