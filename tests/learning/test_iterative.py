import numpy as np
import pytest

from cellbot.learning import (
    CellbotModel,
    DataError,
    Dataset,
    align_commands,
    iterative,
    novel_samples,
    refine,
)

from .conftest import circular_run, heading_bias, known_map

GAIN = known_map(np.radians(-40), (12.0, 10.0), -1)


def _half_integer_bias(u):
    """A disturbance that only shows between the integer training frequencies."""
    f = np.hypot(u[:, 0], u[:, 1])
    return heading_bias(u) + np.column_stack([8 * np.sin(np.pi * f) ** 2, np.zeros(len(u))])


def test_refine_adds_only_uncovered_samples_and_improves_there():
    circular = circular_run(GAIN, noise=1.0, disturbance=_half_integer_bias, seed=1)
    model = CellbotModel.fit(circular, lag_s=0.0)
    tracking = circular_run(
        GAIN, noise=1.0, disturbance=_half_integer_bias, frequencies=(1.5, 2.5, 3.5), seed=2
    )
    repeat = circular_run(GAIN, noise=1.0, disturbance=_half_integer_bias, seed=3)
    assert len(novel_samples(model, repeat)) == 0
    refined, added = refine(model, tracking.merge(repeat))
    assert added == len(tracking)
    assert len(refined.training_u) == len(circular) + len(tracking)
    check = circular_run(GAIN, disturbance=_half_integer_bias, frequencies=(1.5, 2.5, 3.5), seed=4)
    before = np.mean(np.abs(model.predict_velocity(check.command)[0] - check.velocity))
    after = np.mean(np.abs(refined.predict_velocity(check.command)[0] - check.velocity))
    assert after < 0.6 * before
    assert refined.metadata["sources"] == ["synthetic-1", "synthetic-2", "synthetic-3"]


def _closed_loop(u):
    """What tracking shows at the sweeps' own commands and the sweeps do not: motion 3 um/s off."""
    return heading_bias(u) + np.array([3.0, 0.0])


def test_refine_adds_a_runs_samples_near_training_commands_too():
    """A tracking run at the training frequencies (headings a hair apart) moves the bot differently from
    the sweeps: the default rule adds all of it and the model moves towards it; the old novelty radius
    (0.05) added none."""
    model = CellbotModel.fit(circular_run(GAIN, noise=1.0, disturbance=heading_bias, seed=1), lag_s=0.0)
    tracking = circular_run(GAIN, noise=1.0, disturbance=_closed_loop, steps=161, seed=2)
    assert len(novel_samples(model, tracking, min_distance=0.05)) == 0
    refined, added = refine(model, tracking)
    assert added >= len(tracking) - 5  # all but heading 0 at each frequency, an exact repeat
    check = circular_run(GAIN, disturbance=_closed_loop, steps=157, seed=3)
    before = np.mean(np.abs(model.predict_velocity(check.command)[0] - check.velocity))
    after = np.mean(np.abs(refined.predict_velocity(check.command)[0] - check.velocity))
    assert after < 0.7 * before


def test_refine_keeps_the_calibration_and_learns_a_clustered_run_in_the_gp():
    """A run at f_max only, where the bot steps out (it moves at 60 %): refitting the least squares on it
    would shrink the gain everywhere; refine keeps circular training's gain and the GP learns the slow-down
    where the run was."""
    model = CellbotModel.fit(circular_run(GAIN, noise=0.5, seed=1), lag_s=0.0)

    def step_out(u):
        return -0.4 * u @ GAIN.T

    run = circular_run(GAIN, noise=0.5, disturbance=step_out, frequencies=(4.9,), steps=400, seed=2)
    refined, _ = refine(model, run)
    np.testing.assert_array_equal(refined.gain_matrix, model.gain_matrix)
    assert refined.lag_s == model.lag_s  # sweeps at one frequency cannot tell a lag from a rotation
    check = circular_run(GAIN, disturbance=step_out, frequencies=(4.9,), steps=97, seed=3)
    error = np.abs(refined.predict_velocity(check.command)[0] - check.velocity).mean()
    # most of it: the sweep at 5 Hz, 0.1 Hz away, still pulls towards the old speed
    assert error < 0.45 * np.abs(model.predict_velocity(check.command)[0] - check.velocity).mean()
    slow = circular_run(GAIN, frequencies=(1.5,), steps=97, seed=4)  # far from the run: a little spill-over
    spill = np.abs(refined.predict_velocity(slow.command)[0] - slow.velocity).mean()
    assert spill < 0.15 * np.abs(slow.velocity).mean()


def test_refine_refuses_another_unit():
    model = CellbotModel.fit(circular_run(GAIN), lag_s=0.0, with_gp=False)
    run = circular_run(GAIN)
    other = type(run).from_arrays(
        run.time_s, run.position, run.frequency_hz, run.heading_rad, run.velocity, position_unit="px"
    )
    with pytest.raises(DataError, match="px/s"):
        refine(model, other)


def test_refine_calibrates_sigma_on_the_run_so_that_new_runs_like_it_are_covered(tmp_path):
    """Trained on quiet sweeps, used where the noise is three times larger: the run sets sigma's scale."""
    from cellbot.learning import evaluate

    model = CellbotModel.fit(circular_run(GAIN, noise=0.5, disturbance=heading_bias, seed=1), lag_s=0.0)
    noisy = [
        circular_run(GAIN, noise=1.5, disturbance=heading_bias, frequencies=(1.5, 2.5, 3.5), seed=s)
        for s in (2, 3)
    ]
    assert evaluate(model, noisy[1])["within_1sigma"] < 0.45  # over-confident as fitted
    refined, _ = refine(model, noisy[0])
    refined.save(tmp_path / "m.npz")
    loaded = CellbotModel.load(tmp_path / "m.npz")
    assert [gp.std_scale_ for gp in loaded.processes] == [gp.std_scale_ for gp in refined.processes]
    assert all(gp.std_scale_ > 1.1 for gp in loaded.processes)
    score = evaluate(loaded, noisy[1])
    assert 0.6 <= score["within_1sigma"] <= 0.76 and 0.9 <= score["within_2sigma"] <= 0.97
    assert np.allclose(
        loaded.predict_velocity(noisy[1].command)[0], refined.predict_velocity(noisy[1].command)[0]
    )


def _closed_loop_run(lag_frames: int, seed: int, periods: int = 600) -> Dataset:
    """A tracking run as a controller drives it: a new command every period, the motion lag_frames behind."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-3.5, 3.5, (periods, 2))
    cause = np.concatenate([np.repeat(u[:1], lag_frames, axis=0), u[: periods - lag_frames]])
    velocity = cause @ GAIN.T + heading_bias(cause) + rng.normal(0.0, 1.0, (periods, 2))
    time_s = np.arange(periods) * 0.1
    return Dataset.from_arrays(
        time_s, np.cumsum(velocity * 0.1, axis=0), np.hypot(*u.T), np.arctan2(u[:, 1], u[:, 0]), velocity
    )


def test_refine_takes_the_lag_a_closed_loop_run_shows_and_pairs_its_samples_with_it(monkeypatch):
    """Circular training's lag came out a frame short; the run, whose command changes every period, shows
    the lag of two frames, and its samples paired with it teach the model, where paired with the old lag
    they teach it a smeared, slower bot."""
    model = CellbotModel.fit(circular_run(GAIN, noise=1.0, disturbance=heading_bias, seed=1), lag_s=0.1)
    run, check = _closed_loop_run(2, seed=2), _closed_loop_run(2, seed=3)
    refined, _ = refine(model, run)
    assert refined.lag_s == pytest.approx(0.2, abs=0.03)
    monkeypatch.setattr(iterative, "run_lag", lambda model, dataset: model.lag_s)
    old_lag, _ = refine(model, run)

    def error(m: CellbotModel) -> float:
        aligned = align_commands(check, m.lag_s)
        return float(np.abs(m.predict_velocity(aligned.command)[0] - aligned.velocity).mean())

    assert error(refined) < 0.5 * error(old_lag)
