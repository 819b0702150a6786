"""Pixel -> stage calibration from the rig file."""

import math

import numpy as np
import pytest

from cellbot.rig import CalibrationSettings
from cellbot.vision import PixelToStage


def test_flip_scale_and_origin():
    cal = PixelToStage(um_per_px=0.5, flip_y=True, origin_px=(100, 50))
    np.testing.assert_allclose(cal.transform((100, 50)), [0, 0])
    np.testing.assert_allclose(
        cal.transform((110, 40)), [5, 5]
    )  # right and up in the image -> +x, +y on the stage


def test_rotation_is_counter_clockwise_in_the_stage_frame():
    cal = PixelToStage(um_per_px=1.0, rotation_rad=math.pi / 2, flip_y=False)
    np.testing.assert_allclose(cal.transform((1.0, 0.0)), [0.0, 1.0], atol=1e-12)


def test_many_points_at_once():
    cal = PixelToStage(um_per_px=2.0, flip_y=False)
    np.testing.assert_allclose(cal.transform(np.array([[1, 2], [3, 4]])), [[2, 4], [6, 8]])


def test_from_rig_settings():
    cal = PixelToStage.from_settings(
        CalibrationSettings(um_per_px=0.345, rotation_deg=90.0, origin_px=[10, 20])
    )
    np.testing.assert_allclose(cal.transform((10, 10)), [-0.345 * 10, 0.0], atol=1e-12)


def test_bad_scale_is_refused():
    with pytest.raises(ValueError, match="um_per_px"):
        PixelToStage(um_per_px=0.0)
