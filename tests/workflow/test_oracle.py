"""The oracle model: what a perfect learner would fit, from the simulator's noise-free velocity."""

import numpy as np
import pytest

from cellbot.learning.model import CellbotModel
from cellbot.sim.physics.motion import RollingMotion
from cellbot.sim.scenario import load
from cellbot.workflow.demo import DemoSettings, run_workflow
from cellbot.workflow.steps import oracle_model


def truth_of(scenario_name: str):
    motion = RollingMotion(load(scenario_name).physics)

    def true_velocity(u):
        return motion.commanded_velocity(np.arctan2(u[:, 1], u[:, 0]), np.hypot(u[:, 0], u[:, 1]), 1.0)

    return true_velocity


@pytest.mark.parametrize("scenario_name", ["default", "mirrored_coils"])
def test_the_oracle_model_is_the_simulators_velocity_map_with_the_learned_models_lag(scenario_name):
    truth = truth_of(scenario_name)
    rng = np.random.default_rng(3)
    u = rng.uniform(-5, 5, (400, 2))
    u = u[np.hypot(*u.T) <= 5]
    learned = CellbotModel.from_samples(u, truth(u) + rng.normal(0, 3, u.shape), "um/s", 5.0, lag_s=0.2)
    learned.metadata["rig"] = "sim"
    oracle = oracle_model(learned, truth)
    held_out = rng.uniform(-3.5, 3.5, (200, 2))
    error = np.abs(oracle.predict_velocity(held_out)[0] - truth(held_out)).mean()
    linear_error = np.abs(oracle.linear_only().predict_velocity(held_out)[0] - truth(held_out)).mean()
    speed = np.hypot(*truth(held_out).T).mean()
    assert error < 0.02 * speed and error < 0.2 * linear_error, (error, linear_error, speed)
    assert oracle.lag_s == learned.lag_s and oracle.f_max_hz == learned.f_max_hz
    assert oracle.rig == "sim"


def test_the_oracle_needs_a_simulated_rigs_truth(tmp_path):
    def no_rig(run):
        raise AssertionError("nothing may run")

    from cellbot.rig import load_rig

    with pytest.raises(ValueError, match="oracle controller needs the simulator's true velocity"):
        run_workflow(
            no_rig, load_rig(), DemoSettings(out=tmp_path, controllers=("oracle",)), true_velocity=None
        )
