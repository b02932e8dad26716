"""Cornell grasping files that fuzzing broke: each is now a reported problem, never an exception."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from affordgrasp.datasets.cornell import MAX_VERTEX_PX, read_cornell, read_rectangles

_RECT = "253.0 319.7\n309.0 324.0\n307.0 350.0\n251.0 345.6\n"


def _dataset(root, z_text: str) -> None:
    root.mkdir()
    Image.fromarray(np.zeros((4, 6, 3), np.uint8)).save(root / "pcd0100r.png")
    (root / "pcd0100cpos.txt").write_text(_RECT)
    (root / "z.txt").write_text(z_text, encoding="utf-8")


@pytest.mark.parametrize("object_id", ["1" * 5000, "²", "--5", "٣"])
def test_object_ids_that_are_not_small_integers_are_skipped(tmp_path, object_id):
    _dataset(tmp_path / "set", f"0100 {object_id} mug\n")
    dataset = read_cornell(tmp_path / "set")
    assert dataset.samples[0].object_id is None
    assert len(dataset.skipped) == 1 and "expected '<image number> <object id>" in dataset.skipped[0].reason


def test_image_numbers_of_thousands_of_digits_are_skipped(tmp_path):
    _dataset(tmp_path / "set", "1" * 5000 + " 3 mug\n0100 4 cup\n")
    dataset = read_cornell(tmp_path / "set")
    assert dataset.samples[0].object_id == 4
    assert [s.reason[:8] for s in dataset.skipped] == ["line 1: "]


def test_rectangles_far_outside_any_image_are_dropped_with_a_reason(tmp_path):
    path = tmp_path / "pcd0100cpos.txt"
    path.write_text(_RECT.replace("253.0", "1e300") + _RECT)
    rectangles, n_nan, problems = read_rectangles(path)
    assert len(rectangles) == 1 and n_nan == 0
    assert problems == (f"line 1: expected finite vertices within {MAX_VERTEX_PX:g} pixels, got "
                        "[(1e+300, 319.7), (309.0, 324.0), (307.0, 350.0), (251.0, 345.6)]",)


def test_a_cloud_header_of_one_endless_line_is_a_problem(tmp_path):
    _dataset(tmp_path / "set", "0100 3 mug\n")
    (tmp_path / "set" / "pcd0100.txt").write_bytes(b"FIELDS " + b"x" * 3_000_000)
    dataset = read_cornell(tmp_path / "set")
    assert dataset.samples[0].cloud_path is None
    assert "expected a PCD header ending in a DATA line" in dataset.skipped[0].reason
