import json

import numpy as np
import pytest

from cellbot.learning import DataError, Dataset

from .conftest import circular_run


def test_save_load_round_trip_keeps_every_field(tmp_path):
    run = circular_run(np.eye(2), (0.5, -0.5), noise=0.1)
    run.save(tmp_path / "run.npz")
    back = Dataset.load(tmp_path / "run.npz")
    for name in ("time_s", "position", "frequency_hz", "heading_rad", "velocity", "segment"):
        np.testing.assert_array_equal(getattr(back, name), getattr(run, name))
    assert (back.position_unit, back.velocity_unit) == ("um", "um/s")
    assert back.metadata == run.metadata


def test_file_is_plain_arrays_with_a_versioned_json_header(tmp_path):
    circular_run(np.eye(2)).save(tmp_path / "run.npz")
    with np.load(tmp_path / "run.npz", allow_pickle=False) as npz:
        header = json.loads(str(npz["header"]))
    assert header["format"] == "cellbot-dataset" and header["version"] == 1


def test_nan_rows_are_refused_naming_the_field():
    run = circular_run(np.eye(2))
    position = run.position.copy()
    position[[3, 7]] = np.nan
    with pytest.raises(DataError, match=r"position .* 2 rows .*\[3, 7\]"):
        Dataset.from_arrays(run.time_s, position, run.frequency_hz, run.heading_rad, run.velocity)


def test_mismatched_lengths_are_refused():
    with pytest.raises(DataError, match="velocity has shape"):
        Dataset.from_arrays([0, 1], np.zeros((2, 2)), [1, 1], [0, 0], np.zeros((3, 2)))


def test_merge_keeps_runs_apart_and_lists_both_sources():
    a = circular_run(np.eye(2), seed=1)
    b = circular_run(np.eye(2), seed=2)
    merged = a.merge(b)
    assert len(merged) == len(a) + len(b)
    assert set(merged.segment[: len(a)]) == {0} and set(merged.segment[len(a) :]) == {1}
    assert merged.metadata["sources"] == ["synthetic-1", "synthetic-2"]


def test_merge_refuses_different_units():
    a = circular_run(np.eye(2))
    b = Dataset.from_arrays(
        a.time_s, a.position, a.frequency_hz, a.heading_rad, a.velocity, position_unit="px"
    )
    with pytest.raises(DataError, match="--um-per-px"):
        a.merge(b)


def test_subset_starts_a_new_segment_at_each_gap():
    run = circular_run(np.eye(2), frequencies=(1,), steps=10)
    keep = np.ones(10, dtype=bool)
    keep[4:6] = False
    assert run.subset(keep).segment.tolist() == [0, 0, 0, 0, 1, 1, 1, 1]


def test_other_format_versions_are_refused_with_the_fix(tmp_path):
    run = circular_run(np.eye(2))
    arrays = {
        n: getattr(run, n)
        for n in ("time_s", "position", "frequency_hz", "heading_rad", "velocity", "segment")
    }
    header = {"format": "cellbot-dataset", "version": 99, "position_unit": "um", "velocity_unit": "um/s"}
    np.savez(tmp_path / "future.npz", header=np.array(json.dumps(header)), **arrays)
    with pytest.raises(DataError, match="version 99.*reads version 1"):
        Dataset.load(tmp_path / "future.npz")


@pytest.mark.parametrize(
    "content, message", [(b"", "not a cellbot dataset"), (b"garbage", "not a cellbot dataset")]
)
def test_empty_or_garbage_files_are_refused(tmp_path, content, message):
    (tmp_path / "bad.npz").write_bytes(content)
    with pytest.raises(DataError, match=message):
        Dataset.load(tmp_path / "bad.npz")


def test_a_model_file_is_not_taken_for_a_dataset(tmp_path):
    np.savez(tmp_path / "m.npz", header=np.array(json.dumps({"format": "cellbot-model", "version": 1})))
    with pytest.raises(DataError, match="expected a 'cellbot-dataset'"):
        Dataset.load(tmp_path / "m.npz")
