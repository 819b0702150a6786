import json

import numpy as np
import pytest

from cellbot.cli import main

from .conftest import LAB_FILE


@pytest.fixture(scope="module")
def lab_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("lab")
    dataset, model = folder / "lab.npz", folder / "model.npz"
    assert main(["data", "import-legacy", str(LAB_FILE), "--out", str(dataset), "--rig", "lab"]) == 0
    assert main(["learn", "fit", str(dataset), "--out", str(model)]) == 0
    return dataset, model


def test_eval_json_reports_model_linear_and_coverage(lab_files, capsys):
    dataset, model = lab_files
    capsys.readouterr()
    assert main(["learn", "eval", str(model), str(dataset), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["velocity_unit"] == "px/s" and metrics["n"] > 2300
    assert set(metrics["mae"]) == set(metrics["linear_mae"]) == {"x", "y"}
    assert (
        metrics["mae"]["x"] < metrics["linear_mae"]["x"] and metrics["mae"]["y"] < metrics["linear_mae"]["y"]
    )
    assert 0 < metrics["within_1sigma"] < metrics["within_2sigma"] <= 1


def test_fit_prints_the_learned_convention(lab_files, capsys, tmp_path):
    dataset, _ = lab_files
    assert (
        main(["learn", "fit", str(dataset), "--no-gp", "--lag-s", "0", "--out", str(tmp_path / "m.npz")]) == 0
    )
    out = capsys.readouterr().out
    assert "rotation" in out and "a0_hat" in out and "GP off" in out


def test_import_with_scale_and_recomputed_velocity(tmp_path, capsys):
    out = tmp_path / "um.npz"
    assert (
        main(
            [
                "data",
                "import-legacy",
                str(LAB_FILE),
                "--out",
                str(out),
                "--um-per-px",
                "0.65",
                "--recompute-velocity",
            ]
        )
        == 0
    )
    assert "um/s" in capsys.readouterr().out


def _error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    return err


def test_wrong_column_count_is_one_line_exit_2(tmp_path, capsys):
    np.save(tmp_path / "bad.npy", np.ones((4, 5)))
    assert main(["data", "import-legacy", str(tmp_path / "bad.npy"), "--out", str(tmp_path / "x.npz")]) == 2
    assert "7 columns" in _error_line(capsys)


def test_fit_on_a_legacy_file_says_to_import_it(capsys, tmp_path):
    assert main(["learn", "fit", str(LAB_FILE), "--out", str(tmp_path / "m.npz")]) == 2
    assert "cellbot data import-legacy" in _error_line(capsys)


def test_one_frequency_only_is_one_line_exit_2(tmp_path, capsys):
    table = np.load(LAB_FILE)[:480]  # the 1 Hz block only
    np.save(tmp_path / "one.npy", table)
    assert main(["data", "import-legacy", str(tmp_path / "one.npy"), "--out", str(tmp_path / "one.npz")]) == 0
    assert main(["learn", "fit", str(tmp_path / "one.npz"), "--out", str(tmp_path / "m.npz")]) == 2
    assert "at least two" in _error_line(capsys)


def test_eval_with_a_dataset_as_model_is_one_line_exit_2(lab_files, capsys):
    dataset, _ = lab_files
    assert main(["learn", "eval", str(dataset), str(dataset)]) == 2
    assert "expected a 'cellbot-model'" in _error_line(capsys)


def test_refine_adds_nothing_from_the_training_run_itself(lab_files, capsys, tmp_path):
    dataset, model = lab_files
    assert main(["learn", "refine", str(model), str(dataset), "--out", str(tmp_path / "r.npz")]) == 0
    assert "added 0 samples" in capsys.readouterr().out
