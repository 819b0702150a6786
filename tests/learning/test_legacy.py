import numpy as np
import pytest

from cellbot.learning import DataError, SavitzkyGolayVelocity, import_legacy

from .conftest import LAB_FILE


def test_lab_file_imports_in_stage_convention_px(lab_dataset):
    raw = np.load(LAB_FILE)
    assert len(lab_dataset) == 2400
    assert (lab_dataset.position_unit, lab_dataset.velocity_unit) == ("px", "px/s")
    np.testing.assert_allclose(lab_dataset.time_s, np.cumsum(raw[:, 0]) - raw[0, 0])
    np.testing.assert_array_equal(lab_dataset.position, raw[:, 1:3] * [1, -1])  # image y down -> y up
    np.testing.assert_array_equal(lab_dataset.velocity, raw[:, 3:5] * [1, -1])  # file velocity kept
    np.testing.assert_array_equal(lab_dataset.heading_rad, raw[:, 5])
    assert lab_dataset.metadata["sources"] == ["lab_circular_2400.npy"]


def test_scale_converts_to_um():
    scaled = import_legacy(LAB_FILE, um_per_px=0.5)
    raw = np.load(LAB_FILE)
    assert scaled.velocity_unit == "um/s"
    np.testing.assert_allclose(scaled.velocity[:, 0], raw[:, 3] * 0.5)


def test_recomputed_velocity_comes_from_positions():
    recomputed = import_legacy(LAB_FILE, velocity_estimator=SavitzkyGolayVelocity(1.0))
    assert recomputed.metadata["velocity_source"] == "recomputed from positions"
    kept = import_legacy(LAB_FILE)
    assert not np.allclose(recomputed.velocity, kept.velocity)
    np.testing.assert_array_equal(recomputed.position, kept.position)


def _write(tmp_path, array):
    path = tmp_path / "rec.npy"
    np.save(path, array)
    return path


def test_wrong_column_count_names_the_expected_columns(tmp_path):
    with pytest.raises(DataError, match="7 columns .*frame_dt.*got shape \\(5, 6\\)"):
        import_legacy(_write(tmp_path, np.ones((5, 6))))


def test_empty_recording_is_refused(tmp_path):
    with pytest.raises(DataError, match="no rows"):
        import_legacy(_write(tmp_path, np.ones((0, 7))))


def test_nan_rows_are_refused_unless_dropped(tmp_path):
    table = np.load(LAB_FILE)[:100].copy()
    table[10, 2] = np.nan
    path = _write(tmp_path, table)
    with pytest.raises(DataError, match=r"1 rows .*\[10\].*py.*--drop-nan"):
        import_legacy(path)
    assert len(import_legacy(path, drop_nan=True)) == 99


def test_not_an_array_file(tmp_path):
    path = tmp_path / "rec.npy"
    path.write_text("hello")
    with pytest.raises(DataError, match="not a numpy .npy array"):
        import_legacy(path)


def test_missing_file():
    with pytest.raises(DataError, match="no such file"):
        import_legacy("/nonexistent/rec.npy")
