"""Image files: pixels with their stored shape and dtype, conversion on request, damaged files named."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from affordgrasp.errors import CloudFormatError
from affordgrasp.io.images import image_problem, load_image_array


def _pixels(shape: tuple[int, ...], dtype: type, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, np.iinfo(dtype).max, size=shape, endpoint=True).astype(dtype)


def test_color_png_loads_as_stored(tmp_path):
    pixels = _pixels((5, 7, 3), np.uint8)
    Image.fromarray(pixels).save(tmp_path / "c.png")
    array = load_image_array(tmp_path / "c.png")
    assert array.shape == (5, 7, 3) and array.dtype == np.uint8
    np.testing.assert_array_equal(array, pixels)


def test_grey_png_loads_as_stored_or_converted(tmp_path):
    pixels = _pixels((4, 6), np.uint8)
    Image.fromarray(pixels).save(tmp_path / "g.png")
    grey = load_image_array(tmp_path / "g.png")
    assert grey.shape == (4, 6) and grey.dtype == np.uint8
    np.testing.assert_array_equal(grey, pixels)
    rgb = load_image_array(tmp_path / "g.png", mode="RGB")
    assert rgb.shape == (4, 6, 3) and rgb.dtype == np.uint8
    np.testing.assert_array_equal(rgb, np.repeat(pixels[..., None], 3, axis=2))


def test_sixteen_bit_png_keeps_its_values(tmp_path):
    depth_mm = _pixels((3, 8), np.uint16)
    depth_mm[0, 0] = 65535
    Image.fromarray(depth_mm).save(tmp_path / "d.png")
    array = load_image_array(tmp_path / "d.png")
    assert array.shape == (3, 8) and array.dtype == np.uint16
    np.testing.assert_array_equal(array, depth_mm)


def test_text_named_png_is_a_format_error(tmp_path):
    path = tmp_path / "fake.png"
    path.write_text("not an image\n")
    reason = "expected a complete image file, got cannot identify image file"
    with pytest.raises(CloudFormatError, match=reason) as info:
        load_image_array(path)
    assert str(info.value).startswith(f"{path}: ")
    assert image_problem(path).startswith(reason)


def test_missing_and_truncated_files_are_format_errors(tmp_path):
    with pytest.raises(CloudFormatError, match="expected a complete image file") as info:
        load_image_array(tmp_path / "none.png")
    assert str(tmp_path / "none.png") in str(info.value)
    Image.fromarray(_pixels((64, 64, 3), np.uint8)).save(tmp_path / "whole.png")
    whole = (tmp_path / "whole.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(whole[: len(whole) // 2])
    with pytest.raises(CloudFormatError, match="cut.png: expected a complete image file"):
        load_image_array(tmp_path / "cut.png")
    assert image_problem(tmp_path / "whole.png") is None
    assert image_problem(tmp_path / "cut.png").startswith("expected a complete image file, got ")
