"""A tracking run's schedule starts when the first command sent moves the bot: before, the reference waits at
the path's start, and the run lasts that much longer."""

import math

import numpy as np

from cellbot.control import MpcConfig, MpcController
from cellbot.control.references import line
from cellbot.workflow.experiment import TrackingPolicy
from cellbot.workflow.session import Observation

from ..control.fake_model import LAB_LIKE_GAIN, AffineModel


def _lagging(lag_s: float) -> tuple[TrackingPolicy, AffineModel]:
    model = AffineModel(LAB_LIKE_GAIN)
    model.lag_s = lag_s
    return TrackingPolicy(MpcController(MpcConfig(rig="testrig"), model), line([0, 0], [30, 0], 10.0)), model


def _play(policy: TrackingPolicy, plant, late: int) -> tuple[np.ndarray, np.ndarray]:
    """(errors, references) of the policy in closed loop on a plant that moves with the command sent `late`
    periods back."""
    p, sent, errors, references = np.zeros(2), [np.zeros(2)] * late, [], []
    for k in range(policy.periods):
        plan = policy.command(Observation(0.1 * k, p.copy(), np.zeros(2), True, True, p.copy(), "ROLLING"), k)
        references.append(plan.reference_um)
        sent.append(plan.command.control)
        p = p + 0.1 * plant(sent.pop(0))
        errors.append(math.dist(p, policy.path.position(0.1 * (k + 1) - policy.start_s)))
    return np.array(errors), np.array(references)


def test_the_reference_waits_at_the_start_for_the_dead_time():
    policy, model = _lagging(0.2)
    assert policy.start_s == 0.2
    assert policy.periods == 32  # 3 s along the line, 0.2 s waiting
    errors, references = _play(policy, model.velocity, 2)
    np.testing.assert_allclose(references[:3], 0.0, atol=1e-12)  # t = 0, 0.1, 0.2: the start
    np.testing.assert_allclose(references[3], [1.0, 0.0])
    assert errors.max() < 0.2


def test_without_a_lag_the_schedule_starts_at_once():
    policy, _ = _lagging(0.0)
    assert policy.start_s == 0.0 and policy.periods == 30
