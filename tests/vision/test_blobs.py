"""The dark-blob detector: sub-pixel centroids, plausible areas, quality, bad input."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cellbot.vision import DarkBlobDetector
from cellbot.vision.synthetic import clean_disc


@settings(max_examples=150, deadline=None, derandomize=True)
@given(cx=st.floats(24, 40), cy=st.floats(24, 40), radius=st.floats(3.0, 9.0), blur=st.sampled_from([0, 5]))
def test_centroid_of_a_clean_disc_is_within_a_tenth_of_a_pixel(cx, cy, radius, blur):
    blobs = DarkBlobDetector(blur_px=blur).detect(clean_disc((64, 64), cx, cy, radius))
    assert len(blobs) == 1
    assert np.hypot(blobs[0].x_px - cx, blobs[0].y_px - cy) < 0.1


def test_mean_centroid_error_on_clean_discs_is_far_below_a_tenth_of_a_pixel():
    rng = np.random.default_rng(7)
    errors = []
    for _ in range(100):
        cx, cy = rng.uniform(24, 40, 2)
        blob = DarkBlobDetector(blur_px=0).detect(clean_disc((64, 64), cx, cy, rng.uniform(3, 8)))[0]
        errors.append(np.hypot(blob.x_px - cx, blob.y_px - cy))
    assert np.mean(errors) < 0.05


def test_blobs_of_implausible_area_are_ignored():
    image = np.minimum(clean_disc((100, 100), 20, 20, 1.5), clean_disc((100, 100), 70, 70, 30))
    image = np.minimum(image, clean_disc((100, 100), 70, 20, 5))
    blobs = DarkBlobDetector(min_area_px=20, max_area_px=500).detect(image)
    assert [(round(b.x_px), round(b.y_px)) for b in blobs] == [(70, 20)]


def test_darker_rounder_blob_has_higher_quality_and_comes_first():
    image = np.minimum(
        clean_disc((80, 120), 30, 40, 6, level=110), clean_disc((80, 120), 90, 40, 6, level=30)
    )
    blobs = DarkBlobDetector().detect(image)
    assert [round(b.x_px) for b in blobs] == [90, 30]
    assert 0 < blobs[1].quality < blobs[0].quality <= 1


def test_blob_clipped_by_the_border_is_flagged_and_penalised():
    inside = DarkBlobDetector().detect(clean_disc((64, 64), 32, 32, 6))[0]
    clipped = DarkBlobDetector().detect(clean_disc((64, 64), 2, 32, 6))[0]
    assert clipped.touches_border and not inside.touches_border
    assert clipped.quality < inside.quality / 2 + 1e-9


def test_fixed_threshold_is_used_instead_of_the_automatic_one():
    image = clean_disc((64, 64), 32, 32, 6, level=150)  # 25 % darker: below the automatic 30 %
    assert DarkBlobDetector().detect(image) == []
    assert len(DarkBlobDetector(threshold=170).detect(image)) == 1


def test_flat_image_has_no_blob():
    assert DarkBlobDetector().detect(np.full((50, 50), 128, np.uint8)) == []


@pytest.mark.parametrize(
    "kwargs",
    [{"blur_px": 4}, {"threshold": 300}, {"min_area_px": 50, "max_area_px": 10}, {"dark_contrast": 1.5}],
)
def test_bad_parameters_are_refused(kwargs):
    with pytest.raises(ValueError):
        DarkBlobDetector(**kwargs)


def test_non_gray_image_is_refused_with_its_shape():
    with pytest.raises(ValueError, match="2-D uint8"):
        DarkBlobDetector().detect(np.zeros((10, 10, 3), np.uint8))


def test_mask_is_the_threshold_detect_uses():
    image = np.minimum(clean_disc((64, 64), 20, 20, 5, level=60), clean_disc((64, 64), 45, 45, 5, level=150))
    auto = DarkBlobDetector(blur_px=0).mask(image)  # level 0.7 x mean (~196): the faint disc is not dark
    assert auto.dtype == np.uint8 and set(np.unique(auto)) == {0, 255}
    assert auto[20, 20] == 255 and auto[45, 45] == 0 and auto[2, 2] == 0
    fixed = DarkBlobDetector(threshold=160, blur_px=0).mask(image)  # at or below 160 is dark
    assert fixed[45, 45] == 255
    assert len(DarkBlobDetector(threshold=160, blur_px=0).detect(image)) == 2
