import json

import numpy as np
import pytest

from cellbot.learning import CellbotModel, DataError

from .conftest import circular_run, heading_bias, known_map

GAIN = known_map(np.radians(97), (16.0, 12.5), 1)


@pytest.fixture(scope="module")
def run():
    return circular_run(GAIN, (-0.3, -2.0), noise=2.0, disturbance=heading_bias, cycles=2)


@pytest.fixture(scope="module")
def model(run):
    return CellbotModel.fit(run, lag_s=0.0)


def test_prediction_is_gain_times_u_plus_disturbance(model, run):
    u = run.command[::7]
    mean, std = model.predict_velocity(u)
    d_mean, d_std = model.disturbance(u)
    np.testing.assert_allclose(mean, u @ model.gain_matrix.T + d_mean)
    np.testing.assert_array_equal(std, d_std)
    assert mean.shape == std.shape == (len(u), 2)


def test_gp_learns_the_disturbance_the_linear_map_cannot(model, run):
    u = run.command
    truth = u @ GAIN.T + np.array([-0.3, -2.0]) + heading_bias(u)
    linear = model.linear_only().predict_velocity(u)[0]
    full = model.predict_velocity(u)[0]
    assert np.mean(np.abs(full - truth)) < 0.5 * np.mean(np.abs(linear - truth))


def test_linear_only_model_has_constant_drift_and_residual_std(model, run):
    baseline = CellbotModel.fit(run, lag_s=0.0, with_gp=False)
    mean, std = baseline.disturbance(run.command[:5])
    np.testing.assert_array_equal(mean, np.tile(baseline.calibration.drift_, (5, 1)))
    np.testing.assert_array_equal(std, np.tile(baseline.calibration.residual_std_, (5, 1)))
    np.testing.assert_array_equal(baseline.gain_matrix, model.gain_matrix)


def test_saved_model_predicts_bit_identically(model, tmp_path):
    model.save(tmp_path / "model.npz")
    loaded = CellbotModel.load(tmp_path / "model.npz")
    u = np.random.default_rng(0).uniform(-5, 5, (100, 2))
    for a, b in zip(model.predict_velocity(u), loaded.predict_velocity(u)):
        np.testing.assert_array_equal(a, b)
    assert loaded.velocity_unit == "um/s" and loaded.f_max_hz == 5.0
    assert loaded.metadata == {"rig": "synthetic", "sources": ["synthetic-0"]}


def test_linear_model_round_trips_too(run, tmp_path):
    baseline = CellbotModel.fit(run, lag_s=0.0, with_gp=False)
    baseline.save(tmp_path / "linear.npz")
    loaded = CellbotModel.load(tmp_path / "linear.npz")
    assert not loaded.has_gp
    np.testing.assert_array_equal(
        loaded.disturbance(run.command[:3])[1], baseline.disturbance(run.command[:3])[1]
    )


def test_model_file_from_another_version_is_refused_with_the_fix(model, tmp_path):
    path = tmp_path / "model.npz"
    model.save(path)
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    header = json.loads(str(arrays.pop("header")))
    header["version"] = 2
    np.savez(path, header=np.array(json.dumps(header)), **arrays)
    with pytest.raises(
        DataError, match="model format version 2.*reads version 1; refit it with `cellbot learn fit`"
    ):
        CellbotModel.load(path)


def test_model_file_is_loaded_without_pickle(model, tmp_path):
    model.save(tmp_path / "model.npz")
    with np.load(tmp_path / "model.npz", allow_pickle=False) as npz:
        assert all(npz[k].dtype != object for k in npz.files)


def test_bad_command_shape_is_refused(model):
    with pytest.raises(ValueError, match=r"shape \(n, 2\)"):
        model.disturbance(np.zeros(2))
