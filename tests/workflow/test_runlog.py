"""Run logs: open format round trip, crash-safe checkpoints, learning samples."""

import math

import numpy as np
import pytest

from cellbot.control.command import FieldCommand
from cellbot.errors import DataError
from cellbot.workflow.runlog import RunLog
from cellbot.workflow.session import Observation


def obs(k, found=True):
    p = np.array([k * 0.5, -k * 0.25])
    return Observation(k * 0.1, p, np.zeros(2), found, found, p + 0.01, "ACTIVE")


def filled(n=30, lost=()):
    log = RunLog(metadata={"rig": "sim", "name": "t", "dt_s": 0.1})
    for k in range(n):
        log.append(obs(k, k not in lost), FieldCommand(2.0, 0.3, 1.0), reference_um=(k, k))
    return log


def test_round_trip_keeps_every_column_and_metadata(tmp_path):
    log = filled()
    log.save(tmp_path / "r.npz")
    back = RunLog.load(tmp_path / "r.npz")
    assert back.metadata == log.metadata and len(back) == len(log)
    for key in ("time_s", "position_um", "true_position_um", "frequency_hz", "reference_um", "found"):
        np.testing.assert_array_equal(back.array(key), log.array(key))


def test_field_off_is_logged_as_zero_frequency():
    log = RunLog()
    log.append(obs(0), FieldCommand.field_off())
    assert log.array("frequency_hz")[0] == 0.0 and log.array("amplitude")[0] == 0.0
    assert math.isnan(log.array("reference_um")[0, 0])


def test_checkpoints_while_running_so_a_crash_loses_little(tmp_path):
    log = RunLog(path=tmp_path / "r.npz", checkpoint_every=10)
    for k in range(25):
        log.append(obs(k), FieldCommand(1.0, 0.0, 1.0))
    assert len(RunLog.load(tmp_path / "r.npz")) == 20  # the last checkpoint, atomically replaced
    assert not (tmp_path / "r.npz.tmp").exists()


def test_dataset_pairs_each_period_displacement_with_its_command():
    ds = filled(30).to_dataset()
    assert len(ds) == 29  # the last period has no next position
    np.testing.assert_allclose(ds.velocity, np.tile([5.0, -2.5], (29, 1)))
    assert ds.metadata["rig"] == "sim" and ds.velocity_unit == "um/s"


def test_lost_stretches_split_segments_and_short_pieces_are_dropped():
    ds = filled(60, lost=range(25, 28)).to_dataset(min_segment=20)
    assert sorted(set(ds.segment)) == [0, 1]
    assert len(ds) == 24 + 31  # each piece loses its last period
    short = filled(60, lost=range(10, 12)).to_dataset(min_segment=20)
    assert sorted(set(short.segment)) == [0] and len(short) == 47


def test_bad_run_log_file_names_the_file(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(DataError, match="bad.npz"):
        RunLog.load(bad)


def test_a_run_log_whose_columns_disagree_in_length_is_refused_by_name(tmp_path):
    from cellbot.learning.archive import write_archive
    from cellbot.workflow.runlog import COLUMNS, FORMAT, VERSION

    log = filled(5)
    arrays = {k: log.array(k) for k in COLUMNS}
    arrays["found"] = arrays["found"][:3]  # as if a period had been half appended
    write_archive(tmp_path / "torn.npz", FORMAT, VERSION, {"metadata": log.metadata}, arrays)
    with pytest.raises(DataError, match="torn.npz.*'found' column has 3 rows"):
        RunLog.load(tmp_path / "torn.npz")
