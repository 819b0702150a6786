"""A camera that drops a frame in ten stops no workflow command: collect, fit, track and iterate run to
the end at the CLI (exit 0, no traceback), and a fit on data too fragmented for a lag uses the rig's lag."""

import dataclasses
import logging

import numpy as np
import pytest

from cellbot.cli import main
from cellbot.learning import CellbotModel, DataError, Dataset, estimate_lag
from cellbot.sim.scenario import load_default

pytestmark = pytest.mark.slow


def test_the_workflow_commands_survive_dropped_frames(tmp_path, capsys):
    default = load_default()
    murky = dataclasses.replace(
        default,
        name="murky",
        camera=dataclasses.replace(
            default.camera, drop_probability=0.1, blur_sigma_px=2.0, read_noise_levels=3.0
        ),
    )
    scenario = tmp_path / "murky.toml"
    murky.dump(scenario)
    sim = ["--scenario", str(scenario)]
    commands = [
        ["collect", "circular", *sim, "--sweeps", "1", "--out", str(tmp_path / "circ.npz")],
        ["learn", "fit", str(tmp_path / "circ.npz"), "--out", str(tmp_path / "m.npz")],
        [
            "track",
            *sim,
            "--model",
            str(tmp_path / "m.npz"),
            "--size",
            "40",
            "--speed",
            "10",
            "--out",
            str(tmp_path / "t.npz"),
        ],
        [
            "iterate",
            *sim,
            "--model",
            str(tmp_path / "m.npz"),
            "--speed",
            "20",
            "--out",
            str(tmp_path / "m2.npz"),
        ],
    ]
    for argv in commands:
        assert main(argv) == 0, argv
        err = capsys.readouterr().err
        assert "Traceback" not in err, (argv, err)
    dataset = Dataset.load(tmp_path / "circ.npz")
    assert len(np.unique(dataset.segment)) > 20  # the drops did split the recording
    assert len(dataset) > 0.75 * 800  # and most of it is kept
    assert CellbotModel.load(tmp_path / "m2.npz").has_gp


def test_a_fit_on_pieces_too_short_for_a_lag_falls_back_to_the_given_lag(caplog):
    rng = np.random.default_rng(0)
    n = 300
    heading, frequency = rng.uniform(0, 2 * np.pi, n), rng.integers(1, 6, n).astype(float)
    u = np.column_stack([np.cos(heading), np.sin(heading)]) * frequency[:, None]
    velocity = u @ np.array([[0.0, -4.0], [4.0, 0.0]]).T + rng.normal(0, 0.5, (n, 2))
    segment = (2 * np.arange(n)) // 3  # pieces of one and of two samples
    pieces = Dataset.from_arrays(
        np.arange(n) * 0.1, np.zeros((n, 2)), frequency, heading, velocity, segment=segment
    )
    with pytest.raises(DataError, match="too short to estimate a lag.*--lag-s"):
        estimate_lag(pieces)
    with caplog.at_level(logging.WARNING):
        model = CellbotModel.fit(pieces, with_gp=False, fallback_lag_s=0.1)
    assert model.lag_s == 0.1
    assert "using the rig's lag of 0.1 s" in caplog.text
