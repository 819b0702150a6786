"""Online GP updates: incremental conditioning equals a refit, and the guard refuses what would harm."""

import copy
import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cellbot.learning import BinnedGaussianProcess, CellbotModel, Dataset, align_commands
from cellbot.learning.gaussian_process import bin_samples
from cellbot.learning.online import OnlineGaussianProcess, OnlineLearner, OnlineSettings

from .conftest import circular_run, heading_bias, known_map

WIDTH = 0.3 * 0.4  # bin_fraction * length scale of the GP below


def _gp() -> BinnedGaussianProcess:
    gp = BinnedGaussianProcess()
    gp.set_hyperparameters(0.8, 0.4, 0.05)
    return gp


def _at_cell_centres(cells: np.ndarray) -> np.ndarray:
    """Inputs at the centres of grid cells: binning them keeps them where they are."""
    return (cells + 0.5) * WIDTH


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    prior=st.integers(10, 60),
    stream=st.integers(1, 120),
    max_count=st.sampled_from([1000, 4]),
)
def test_incremental_updates_equal_a_refit_on_the_same_data(seed, prior, stream, max_count):
    """Samples (repeats included) streamed into a prior fit give the posterior of one conditioning on
    the binned union; with a small max_count, of the moving-average targets the online GP reports."""
    rng = np.random.default_rng(seed)
    cells = rng.integers(-8, 8, (prior + stream, 2))
    x = _at_cell_centres(cells)
    y = np.sin(3 * x[:, 0]) + rng.normal(0, 0.2, len(x))
    online = OnlineGaussianProcess(
        _gp().condition(*bin_samples(x[:prior], y[:prior], WIDTH)), max_count=max_count
    )
    for xi, yi in zip(x[prior:], y[prior:]):
        assert online.fits(xi)
        online.add(xi, yi)
    if max_count == 1000:  # no forgetting: exactly the offline binning of all samples
        inputs, targets, counts = bin_samples(x, y, WIDTH)
        order = np.lexsort(np.floor(online.gp.inputs_ / WIDTH).T[::-1])
        np.testing.assert_allclose(online.gp.inputs_[order], inputs, atol=1e-12)
        np.testing.assert_allclose(online.gp.targets_[order], targets, atol=1e-12)
        np.testing.assert_array_equal(online.gp.counts_[order], counts)
    refit = _gp().condition(*online.state())
    grid = rng.uniform(-1, 1, (40, 2))
    for got, want in zip(online.gp.predict(grid), refit.predict(grid)):
        np.testing.assert_allclose(got, want, atol=1e-6)
    np.testing.assert_allclose(online.gp.alpha_, refit.alpha_, atol=1e-6)


def test_a_full_buffer_refuses_new_cells_and_keeps_known_ones():
    x = _at_cell_centres(np.array([[0, 0], [1, 0], [0, 1]] * 4))
    online = OnlineGaussianProcess(_gp().condition(*bin_samples(x, np.ones(len(x)), WIDTH)), max_bins=3)
    assert online.fits(x[0]) and not online.fits(_at_cell_centres(np.array([5, 5])))
    with pytest.raises(ValueError, match="buffer full"):
        online.add(_at_cell_centres(np.array([5, 5])), 1.0)
    online.add(x[0], 2.0)
    assert online.size == 3


# ---- the guard ---------------------------------------------------------------------------


G = known_map(1.66, (5.7, 4.7), 1)


@functools.cache
def _fitted() -> CellbotModel:
    data = circular_run(G, (0.3, -0.7), noise=0.5, disturbance=heading_bias, cycles=2, seed=3)
    return CellbotModel.fit(data, lag_s=0.0, f_max_hz=5.0)


def _model() -> CellbotModel:
    return copy.deepcopy(_fitted())


def _stream(n, rng, disturbance=heading_bias):
    """Tracking-like commands (3..5 Hz, turning heading) and their measured velocity."""
    heading = np.cumsum(rng.normal(0.08, 0.05, n))
    f = 3 + 2 * rng.random(n)
    u = f[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
    return u, u @ G.T + np.array([0.3, -0.7]) + disturbance(u) + rng.normal(0, 0.5, (n, 2))


def test_the_guard_refuses_outliers_and_frozen_frames_and_learns_a_changed_disturbance():
    rng = np.random.default_rng(0)
    learner = OnlineLearner(_model())
    offline = _model()

    def shifted(u):  # the disturbance changes: the dish tilts (a step of 3 um/s)
        return heading_bias(u) + np.array([3.0, -2.0])

    u, v = _stream(600, rng, shifted)
    outliers = set(range(20, 600, 37))
    frozen = set(range(30, 600, 50))
    for k in range(600):
        velocity = v[k] + 200.0 if k in outliers else (np.zeros(2) if k in frozen else v[k])
        reason = learner.learn(u[k], velocity)
        if k in outliers:
            assert reason is not None and "sigma from the model" in reason, k
        if k in frozen:
            assert reason is not None and "frozen camera" in reason
    assert (
        len(outliers) <= learner.counts["outlier"] <= len(outliers) + 3
    )  # + the first samples after the step
    assert learner.counts["frozen camera"] == len(frozen)
    assert learner.counts["learned"] > 300
    test_u, test_v = _stream(300, np.random.default_rng(1), shifted)
    error_online = np.abs(learner.model.predict_velocity(test_u)[0] - test_v).mean()
    error_offline = np.abs(offline.predict_velocity(test_u)[0] - test_v).mean()
    assert error_online < 0.7 * error_offline  # it learned the step (1.55 vs 2.48 um/s)
    assert learner.holdout_mae[-1] < learner.holdout_mae[0]  # and its held-back error fell
    assert learner.model.revision == len(learner.holdout_mae)  # every check announces the model it leaves
    report = learner.report()
    assert {e["kind"] for e in report["events"]} >= {"outlier", "frozen camera"}


def test_updates_that_make_the_held_back_error_worse_are_rolled_back():
    """A stretch of misdetections long enough to pass the outlier check (another object tracked for
    20 periods) is learned at first, then rolled back when the held-back samples disagree."""
    rng = np.random.default_rng(2)
    learner = OnlineLearner(_model(), OnlineSettings(check_every=10, holdout_every=3))
    u, v = _stream(400, rng)
    for k in range(400):
        learner.learn(u[k], v[k] + (np.array([8.0, 8.0]) if 200 <= k < 215 else 0.0))
    assert learner.counts["rolled back"] >= 1
    event = next(e for e in learner.events if e["kind"] == "rolled back")
    assert "raised the held-back error" in event["reason"]
    learned_u, _ = learner.learned_samples()
    assert len(learned_u) == learner.counts["learned"]
    refit = _gp()  # the model after the roll-back is the posterior of what it kept
    for gp in learner.model.processes:
        refit.set_hyperparameters(gp.constant_, gp.length_scale_, gp.noise_level_)
        refit.condition(gp.inputs_.copy(), gp.targets_.copy(), gp.counts_.copy())
        np.testing.assert_allclose(gp.alpha_, refit.alpha_, atol=1e-6)


def test_a_full_buffer_is_refused_and_recorded():
    learner = OnlineLearner(_model(), OnlineSettings(max_bins=1))
    u, v = _stream(50, np.random.default_rng(4))
    for k in range(50):
        learner.learn(u[k], v[k])
    assert learner.counts["buffer full"] > 0
    assert any("buffer full" in e["reason"] for e in learner.events)


def test_observe_pairs_each_velocity_with_the_command_lag_s_before():
    model = _model()
    model.lag_s = 0.2
    learner = OnlineLearner(model)
    seen = []
    learner.learn = lambda u, v, step: seen.append((u.copy(), v.copy()))
    commands = np.arange(10.0)[:, None] * [1.0, 0.0]
    for k in range(10):
        position = None if k == 6 else np.array([k * k * 0.1, 0.0])
        learner.observe(0.1 * k, position, commands[k - 1] if k else None)
    # the velocity of period k - 1, (p_k - p_{k-1}) / dt = 2k - 1, goes with the command of period k - 3;
    # frame 6 is lost, so nothing after it has a seen stretch reaching back 0.2 s by frame 9
    assert [float(u[0]) for u, _ in seen] == [0.0, 1.0, 2.0]
    np.testing.assert_allclose([float(v[0]) for _, v in seen], [5.0, 7.0, 9.0])


def test_a_lag_between_periods_pairs_the_velocity_with_the_time_weighted_mean_of_two_commands():
    """As align_commands does offline: with a lag of 1.25 periods, the motion of period k comes a quarter
    from the command of period k - 2 and three quarters from that of period k - 1."""
    model = _model()
    model.lag_s = 0.125
    learner = OnlineLearner(model)
    seen = []
    learner.learn = lambda u, v, step: seen.append(u.copy())
    commands = np.arange(8.0)[:, None] * [1.0, 0.0]
    for k in range(8):
        learner.observe(0.1 * k, np.array([k * 0.1, 0.0]), commands[k - 1] if k else None)
    # period k - 1 (from t = 0.1 (k - 1)) completes at frame k; its causes are the commands of k - 3 and k - 2
    np.testing.assert_allclose([float(u[0]) for u in seen], [k - 3 + 0.75 for k in range(3, 8)])
    dataset = Dataset.from_arrays(
        0.1 * np.arange(8), np.zeros((8, 2)), commands[:, 0], np.zeros(8), np.zeros((8, 2))
    )
    offline = align_commands(dataset, 0.125).frequency_hz
    np.testing.assert_allclose(offline, [k + 0.75 for k in range(6)])  # period k: k - 1.25, the same rule


def test_a_sample_whose_command_jumped_next_to_it_is_refused():
    """With lag 0 only the command before can mix into a period's motion; with a lag of a period, the
    one after too (the true latency may be shorter than the estimate)."""
    commands = np.array([[3.0, 0.0]] * 4 + [[-3.0, 0.0]] * 4)  # the heading flips after period 3
    for lag_s, expected in ((0.0, [5]), (0.1, [5, 6])):
        model = _model()
        model.lag_s = lag_s
        learner = OnlineLearner(model)
        # the bot moves as the model says (so no sample is an outlier), the lag after its command
        causes = commands[np.maximum(np.arange(8) - round(lag_s / 0.1), 0)]
        steps = 0.1 * model.predict_velocity(causes)[0]
        positions = np.vstack([np.zeros(2), np.cumsum(steps, axis=0)])
        reasons = [learner.observe(0.1 * k, positions[k], commands[k - 1] if k else None) for k in range(8)]
        assert [k for k, r in enumerate(reasons) if r and "command changed by 6.00 Hz" in r] == expected
        assert learner.counts["command not steady"] == len(expected)


def test_the_model_left_behind_has_its_sigma_scaled_on_the_runs_prequential_misses():
    """Samples three times noisier than training: their misses, each under the model before it learned
    them, widen sigma so that about 68 % of new samples like them fall within it."""
    from cellbot.learning.evaluation import score

    rng = np.random.default_rng(4)
    learner = OnlineLearner(_model())
    u, v = _stream(300, rng)
    noisy = v + rng.normal(0, 1.5, v.shape)
    for k in range(300):
        learner.learn(u[k], noisy[k])
    left = learner.updated_model("run")
    assert all(gp.std_scale_ > 1.5 for gp in left.processes)
    assert all(gp.std_scale_ == 1.0 for gp in learner.model.processes)  # the live model is untouched
    test_u, test_v = _stream(400, np.random.default_rng(5))
    test_v = test_v + np.random.default_rng(6).normal(0, 1.5, test_v.shape)
    mean, std = left.predict_velocity(test_u)
    within = score(test_v, mean, std, mean, "um/s")["within_1sigma"]
    assert 0.55 <= within <= 0.8
