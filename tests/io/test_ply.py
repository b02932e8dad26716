"""PLY files: other vertex properties kept, damaged files named with their counts."""

from __future__ import annotations

import numpy as np
import plyfile
from tests.io.helpers import assert_format_error

from affordgrasp.io.clouds import read_cloud, write_cloud


def test_ply_keeps_other_properties(tmp_path):
    vertex = np.array(
        [(0.1, 0.2, 0.3, 0.0, 0.0, 1.0, 7, 1, 2, 3, 200), (1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 9, 4, 5, 6, 255)],
        dtype=[("x", "f8"), ("y", "f8"), ("z", "f8"), ("nx", "f4"), ("ny", "f4"), ("nz", "f4"),
               ("intensity", "u2"), ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")],
    )
    face = np.array([([0, 1, 1],)], dtype=[("vertex_indices", "i4", (3,))])
    elements = [plyfile.PlyElement.describe(vertex, "vertex"), plyfile.PlyElement.describe(face, "face")]
    plyfile.PlyData(elements, text=True).write(str(tmp_path / "m.ply"))
    back = read_cloud(tmp_path / "m.ply")
    np.testing.assert_array_equal(back.points_m, [[0.1, 0.2, 0.3], [1.0, 2.0, 3.0]])
    assert back.colors_rgb.tolist() == [[1, 2, 3], [4, 5, 6]]
    assert set(back.fields) == {"nx", "ny", "nz", "intensity", "alpha"}
    assert back.fields["intensity"].tolist() == [7, 9]


def test_damaged_ply(tmp_path, cloud):
    path = write_cloud(tmp_path / "binary.ply", cloud[0], encoding="binary")
    whole = path.read_bytes()
    path.write_bytes(whole[: len(whole) - 12 * 50 - 5])
    assert_format_error(path, "truncated: header declares 257 vertex entries, file holds 206")
    path = write_cloud(tmp_path / "ascii.ply", cloud[0], encoding="ascii")
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(b"".join(lines[:-57]))
    assert_format_error(path, "truncated: header declares 257 vertex entries, file holds 200")
    path.write_bytes(b"".join(lines[:-57]) + lines[-57][:10])
    assert_format_error(path, "row 200: property '.': early end-of-line")
    path = tmp_path / "bad.ply"
    path.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n")
    assert_format_error(path, "expected vertex properties x, y, z, got x")
    path.write_bytes(b"ply\nformat ascii 1.0\nelement point 1\nproperty float x\nend_header\n1\n")
    assert_format_error(path, "expected a 'vertex' element, got \\['point'\\]")
    path.write_bytes(b"not a ply at all\n")
    assert_format_error(path, "malformed")
    path.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                     b"property float z\nend_header\n1 2 zero\n")
    assert_format_error(path, "malformed input")
    path.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                     b"property float z\nproperty float red\nproperty float green\nproperty float blue\n"
                     b"end_header\n1 2 3 0.5 0.5 0.5\n")
    assert_format_error(path, "expected red/green/blue as integers 0-255, got 0.5")
