"""The [camera], [vision], [calibration] and [estimator] rig sections: they build the cores; errors name the field."""

import pytest

from cellbot.estimation import StateEstimator
from cellbot.rig import SettingsError, load_rig
from cellbot.vision import CellbotTracker, PixelToStage


def rig_file(tmp_path, body: str):
    path = tmp_path / "rig.toml"
    path.write_text('name = "t"\n' + body)
    return path


def test_sections_build_the_tracker_calibration_and_estimator(tmp_path):
    rig = load_rig(
        rig_file(
            tmp_path,
            "[vision]\nroi_px = 128\nblur_px = 3\n[calibration]\num_per_px = 0.5\n"
            "origin_px = [10, 20]\n[estimator]\nwindow = 5\npolyorder = 1\n",
        )
    )
    assert CellbotTracker.from_settings(rig.vision).roi_px == 128
    assert tuple(PixelToStage.from_settings(rig.calibration).transform((12, 20))) == (1.0, 0.0)
    assert StateEstimator.from_settings(rig.estimator).window == 5


@pytest.mark.parametrize(
    "body, field",
    [
        ("[vision]\nblur_px = 4\n", "vision: blur_px is an odd kernel side"),
        ("[vision]\nmin_area_px = 500\nmax_area_px = 100\n", "vision: need 0 < min_area_px < max_area_px"),
        ("[vision]\nthreshhold = 3\n", "vision: unknown key(s) threshhold"),
        ("[calibration]\norigin_px = [1.0]\n", "calibration: origin_px is [x, y]"),
        ("[calibration]\num_per_px = -1\n", "calibration: um_per_px = -1.0 is not above 0.0"),
        (
            "[estimator]\nwindow = 3\npolyorder = 2\n",
            "estimator: need polyorder >= 1 and window >= polyorder + 2",
        ),
        ("[camera]\nroi = [0, 0, 0, 10]\n", "camera: roi is [x, y, width, height]"),
        ("[camera]\nexposure_us = -5\n", "camera: exposure_us = -5.0 is below 0.0"),
    ],
)
def test_bad_settings_name_the_file_and_section(tmp_path, body, field):
    with pytest.raises(SettingsError) as info:
        load_rig(rig_file(tmp_path, body))
    assert str(info.value).startswith(str(tmp_path / "rig.toml")) and field in str(info.value)
