"""Augmentation of training crops: seeded, shape-safe, and the object kept where a mask says so."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from affordgrasp.errors import InputError
from affordgrasp.perception.augment import AugmentOptions, augment, augmented_copies

# Every photometric change off: only framing and the background act.
STILL = AugmentOptions(exposure_stops=(0.0, 0.0), gamma=(1.0, 1.0), channel_gain=(1.0, 1.0), blur_px=(0.0, 0.0),
                       noise_std=(0.0, 0.0), jpeg_quality=(100, 100), crop_jitter=0.0, background_p=1.0)


def _crop(h=40, w=30, seed=0):
    rng = np.random.default_rng(seed)
    image = np.full((h, w, 3), 200, np.uint8)
    image[h // 4:3 * h // 4, w // 4:3 * w // 4] = rng.integers(0, 255, size=3, dtype=np.uint8)
    mask = np.zeros((h, w), np.uint8)
    mask[h // 4:3 * h // 4, w // 4:3 * w // 4] = 255
    return image, mask


def test_same_seed_same_copies_and_copies_differ():
    image, mask = _crop()
    first = augmented_copies(image, index=3, copies=3, seed=7, mask=mask)
    again = augmented_copies(image, index=3, copies=3, seed=7, mask=mask)
    assert all(np.array_equal(a, b) for a, b in zip(first, again))
    assert not np.array_equal(first[0], first[1])
    other = augmented_copies(image, index=4, copies=1, seed=7, mask=mask)[0]
    assert not np.array_equal(first[0], other)
    assert augmented_copies(image, index=0, copies=0) == []


def test_the_background_changes_and_the_object_stays():
    image, mask = _crop()
    out = augment(image, np.random.default_rng(1), STILL, mask=mask)
    inside = mask > 0
    # JPEG at quality 100 moves a flat colour by a grey level or two at most, away from its edges.
    core = np.zeros_like(inside)
    core[12:28, 10:20] = True
    assert np.abs(out[core].astype(int) - image[core].astype(int)).max() <= 3
    assert np.abs(out[~inside].astype(int) - image[~inside].astype(int)).mean() > 5


def test_without_a_mask_the_background_is_kept():
    image, _ = _crop()
    out = augment(image, np.random.default_rng(1), STILL)
    # Chroma subsampling blurs the square's colour edges; everywhere else the crop is unchanged.
    assert np.abs(out.astype(int) - image.astype(int)).mean() < 2
    assert np.abs(out[:8].astype(int) - image[:8].astype(int)).max() <= 3


def test_exposure_moves_brightness_the_right_way():
    image, _ = _crop()
    image[:] = 100
    brighter = AugmentOptions(exposure_stops=(1.0, 1.0), gamma=(1.0, 1.0), channel_gain=(1.0, 1.0),
                              blur_px=(0.0, 0.0), noise_std=(0.0, 0.0), jpeg_quality=(100, 100), crop_jitter=0.0)
    out = augment(image, np.random.default_rng(0), brighter)
    # One stop doubles linear light: 100 -> 255 * (2 (100/255)^2.2)^(1/2.2) ~ 137.
    assert abs(float(out.mean()) - 255 * (2 * (100 / 255) ** 2.2) ** (1 / 2.2)) < 2


@settings(max_examples=40, deadline=None)
@given(h=st.integers(2, 64), w=st.integers(2, 64), seed=st.integers(0, 2**32 - 1), with_mask=st.booleans())
def test_any_crop_gives_an_rgb_crop_near_its_size(h, w, seed, with_mask):
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    mask = rng.integers(0, 2, size=(h, w), dtype=np.uint8) if with_mask else None
    out = augment(image, rng, mask=mask)
    assert out.dtype == np.uint8 and out.ndim == 3 and out.shape[2] == 3
    jitter = AugmentOptions().crop_jitter
    assert abs(out.shape[0] - h) <= max(2, jitter * h + 1) and abs(out.shape[1] - w) <= max(2, jitter * w + 1)


@pytest.mark.parametrize("bad", [
    {"exposure_stops": (1.0, -1.0)}, {"gamma": (0.0, 1.0)}, {"blur_px": (float("nan"), 1.0)},
    {"jpeg_quality": (0, 90)}, {"crop_jitter": 0.5}, {"background_p": 1.5}])
def test_options_check_themselves(bad):
    with pytest.raises(InputError, match="expected"):
        AugmentOptions(**bad)


@pytest.mark.parametrize("image, mask", [
    (np.zeros((10, 10), np.uint8), None), (np.zeros((10, 10, 3), np.float32), None),
    (np.zeros((1, 10, 3), np.uint8), None), (np.zeros((10, 10, 3), np.uint8), np.zeros((9, 10)))])
def test_bad_images_are_refused(image, mask):
    with pytest.raises(InputError, match="expected"):
        augment(image, np.random.default_rng(0), mask=mask)


def test_copies_must_be_a_count():
    image, _ = _crop()
    with pytest.raises(InputError, match="copies"):
        augmented_copies(image, index=0, copies=-1)
