"""NumPy and text clouds: exact float64, optional colors, comments, damaged files."""

from __future__ import annotations

import numpy as np
import pytest
from tests.io.helpers import assert_format_error

from affordgrasp.io.clouds import read_cloud


def test_npy_round_trip_is_exact_for_float64(tmp_path, cloud):
    points, colors = cloud
    np.save(tmp_path / "xyz.npy", points)
    np.save(tmp_path / "xyzrgb.npy", np.column_stack([points, colors]))
    np.testing.assert_array_equal(read_cloud(tmp_path / "xyz.npy").points_m, points)
    back = read_cloud(tmp_path / "xyzrgb.npy")
    np.testing.assert_array_equal(back.points_m, points)
    np.testing.assert_array_equal(back.colors_rgb, colors)


def test_npz_with_and_without_colors(tmp_path, cloud):
    points, colors = cloud
    np.savez(tmp_path / "a.npz", points=points, colors=colors, note=np.array([1]))
    np.savez(tmp_path / "b.npz", points=points.astype(np.float32))
    back = read_cloud(tmp_path / "a.npz")
    np.testing.assert_array_equal(back.points_m, points)
    np.testing.assert_array_equal(back.colors_rgb, colors)
    assert read_cloud(tmp_path / "b.npz").colors_rgb is None


def test_xyz_text_with_comments_and_colors(tmp_path):
    path = tmp_path / "scan.xyz"
    path.write_text("# exported scan\n0.1 0.2 0.3 255 0 10\n\n  -1e-3\t2.5 0  1 2 3  # trailing note\n")
    back = read_cloud(path)
    np.testing.assert_array_equal(back.points_m, [[0.1, 0.2, 0.3], [-1e-3, 2.5, 0.0]])
    np.testing.assert_array_equal(back.colors_rgb, [[255, 0, 10], [1, 2, 3]])
    path.with_suffix(".txt").write_text("1 2 3\n")
    assert read_cloud(path.with_suffix(".txt"), units="cm").points_m.tolist() == [[0.01, 0.02, 0.03]]


def test_damaged_numpy_files(tmp_path):
    np.save(tmp_path / "four.npy", np.zeros((5, 4)))
    assert_format_error(
        tmp_path / "four.npy", r"expected 3 columns \(x y z\) or 6 \(x y z r g b\), got shape \(5, 4\)"
    )
    np.save(tmp_path / "text.npy", np.array([["a", "b", "c"]]))
    assert_format_error(tmp_path / "text.npy", "expected numeric array, got dtype <U1")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    assert_format_error(tmp_path / "obj.npy", "malformed")
    np.save(tmp_path / "color.npy", np.column_stack([np.zeros((2, 3)), [[1, 2, 300], [0, 0, 0]]]))
    assert_format_error(tmp_path / "color.npy", "expected columns r g b as integers 0-255, got 300")
    whole = (tmp_path / "four.npy").read_bytes()
    (tmp_path / "cut.npy").write_bytes(whole[:-20])
    assert_format_error(tmp_path / "cut.npy",
                        r"truncated: array: header shape \(5, 4\) of float64 needs 160 bytes, file holds 140")
    np.savez(tmp_path / "nopoints.npz", xyz=np.zeros((2, 3)))
    assert_format_error(tmp_path / "nopoints.npz", r"expected key 'points', got \['xyz'\]")
    np.savez(tmp_path / "shape.npz", points=np.zeros((2, 3)), colors=np.zeros((3, 3), dtype=np.uint8))
    assert_format_error(tmp_path / "shape.npz", r"expected 'colors' of shape \(2, 3\), got \(3, 3\)")
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 not really a zip")
    assert_format_error(tmp_path / "junk.npz", "malformed")


@pytest.mark.parametrize(
    ("content", "pattern"),
    [
        ("", "no point rows"),
        ("# only a comment\n\n", "no point rows"),
        ("1 2 3\n4 5 x\n", "could not convert string 'x'"),
        ("1 2 3\n4 5\n", "malformed"),
        ("1 2 3 4\n", r"expected 3 columns .* got shape \(1, 4\)"),
        ("1 2 3 4 5 6.5\n", "expected columns r g b as integers 0-255, got 6.5"),
    ],
)
def test_malformed_text(tmp_path, content, pattern):
    path = tmp_path / "bad.xyz"
    path.write_text(content)
    assert_format_error(path, pattern)
