"""Point-cloud file I/O: round trips, every field kept, damaged files, atomic writes."""

from __future__ import annotations

import dataclasses
import os
import struct
from pathlib import Path

import numpy as np
import plyfile
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pypcd4 import Encoding, MetaData, PointCloud

from affordgrasp.errors import CloudFormatError, InputError
from affordgrasp.io.clouds import READ_EXTENSIONS, Cloud, read_cloud, write_cloud

DATA = Path(__file__).parent / "data"
ENCODINGS = [
    (".pcd", "binary"), (".pcd", "ascii"), (".pcd", "binary_compressed"),
    (".ply", "binary"), (".ply", "ascii"),
]


@pytest.fixture
def cloud() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(7)
    return rng.normal(scale=0.3, size=(257, 3)), rng.integers(0, 256, size=(257, 3), dtype=np.uint8)


def _as_float32(points: np.ndarray) -> np.ndarray:
    return points.astype(np.float32).astype(np.float64)


def _pcd_header(fields: str, size: str, type_: str, points: int, data: str) -> bytes:
    count = " ".join("1" for _ in fields.split())
    return (
        f"# .PCD v0.7\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {type_}\nCOUNT {count}\n"
        f"WIDTH {points}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA {data}\n"
    ).encode()


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize(("suffix", "encoding"), ENCODINGS)
def test_round_trip_keeps_points_to_float32_and_colors_exactly(tmp_path, cloud, suffix, encoding):
    points, colors = cloud
    path = write_cloud(tmp_path / f"c{suffix}", points, colors_rgb=colors, encoding=encoding)
    back = read_cloud(path)
    np.testing.assert_array_equal(back.points_m, _as_float32(points))
    np.testing.assert_array_equal(back.colors_rgb, colors)
    assert (back.width, back.height) == (len(points), 1)
    assert dict(back.fields) == {}


@pytest.mark.parametrize(("suffix", "encoding"), ENCODINGS)
def test_round_trip_without_colors(tmp_path, cloud, suffix, encoding):
    points, _ = cloud
    back = read_cloud(write_cloud(tmp_path / f"c{suffix}", points, encoding=encoding))
    np.testing.assert_array_equal(back.points_m, _as_float32(points))
    assert back.colors_rgb is None


@settings(max_examples=30, deadline=None)
@given(
    points=arrays(np.float64, st.tuples(st.integers(0, 40), st.just(3)),
                  elements=st.floats(-1e4, 1e4, width=32) | st.just(np.nan)),
    encoding=st.sampled_from(ENCODINGS),
)
def test_round_trip_property(tmp_path_factory, points, encoding):
    suffix, name = encoding
    path = write_cloud(tmp_path_factory.mktemp("rt") / f"c{suffix}", points, encoding=name)
    np.testing.assert_array_equal(read_cloud(path).points_m, _as_float32(points))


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


def test_units_scale_coordinates_and_viewpoint(tmp_path):
    body = _pcd_header("x y z", "4 4 4", "F F F", 1, "ascii").replace(
        b"VIEWPOINT 0 0 0 1 0 0 0", b"VIEWPOINT 100 -200 300 0.7071068 0 0 0.7071068"
    ) + b"1000 0 -500\n"
    (tmp_path / "v.pcd").write_bytes(body)
    back = read_cloud(tmp_path / "v.pcd", units="mm")
    np.testing.assert_allclose(back.points_m, [[1.0, 0.0, -0.5]])
    expected = np.eye(4)
    expected[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90 degrees about z
    expected[:3, 3] = [0.1, -0.2, 0.3]
    np.testing.assert_allclose(back.sensor2cloud, expected, atol=1e-6)
    with pytest.raises(InputError, match="expected units in"):
        read_cloud(tmp_path / "v.pcd", units="km")


def test_no_viewpoint_header_means_no_sensor_pose(tmp_path, cloud):
    (tmp_path / "v.pcd").write_bytes(
        b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n"
    )
    back = read_cloud(tmp_path / "v.pcd")
    assert back.sensor2cloud is None  # also: COUNT and HEIGHT are optional
    assert back.points_m.tolist() == [[1.0, 2.0, 3.0]]
    assert read_cloud(write_cloud(tmp_path / "p.ply", cloud[0])).sensor2cloud is None


# --------------------------------------------------------------------------- fields, colors, layout


def test_cornell_grasping_format(tmp_path):
    """Header and first rows as in the Cornell grasping data set's pcd0100.txt (millimetres)."""
    path = DATA / "pcd0100.txt"
    back = read_cloud(path, units="mm")
    assert len(back) == 12
    np.testing.assert_allclose(back.points_m[0], [1.924064, -0.647111, -0.1194176], rtol=1e-6)
    assert set(back.fields) == {"index"}
    assert back.fields["index"].dtype == np.uint32
    assert back.fields["index"][:4].tolist() == [25547, 25548, 25549, 25550]
    np.testing.assert_array_equal(back.colors_rgb, np.zeros((12, 3), dtype=np.uint8))
    np.testing.assert_array_equal(back.sensor2cloud, np.eye(4))
    # The same bytes under a .pcd name read the same.
    copy = tmp_path / "pcd0100.pcd"
    copy.write_bytes(path.read_bytes())
    np.testing.assert_array_equal(read_cloud(copy, units="mm").points_m, back.points_m)


@pytest.mark.parametrize("encoding", [Encoding.ASCII, Encoding.BINARY, Encoding.BINARY_COMPRESSED])
def test_pcd_keeps_every_field(tmp_path, encoding):
    n = 50
    rng = np.random.default_rng(3)
    xyz = rng.normal(size=(n, 3)).astype(np.float32)
    colors = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    normals = rng.normal(size=(n, 3)).astype(np.float32)
    label = rng.integers(0, 9, size=n).astype(np.uint16)
    signature = rng.integers(-5, 5, size=(n, 2)).astype(np.int32)
    columns = [xyz[:, 0], xyz[:, 1], xyz[:, 2], PointCloud.encode_rgb(colors), normals[:, 0], normals[:, 1],
               normals[:, 2], label, signature[:, 0], signature[:, 1]]
    metadata = MetaData(
        fields=("x", "y", "z", "rgb", "normal_x", "normal_y", "normal_z", "label", "sig"),
        size=(4,) * 7 + (2, 4), type=("F",) * 7 + ("U", "I"), count=(1,) * 8 + (2,), points=n, width=n,
    )
    pc = PointCloud(metadata, np.rec.fromarrays(columns, dtype=metadata.build_dtype()))
    pc.save(tmp_path / "f.pcd", encoding=encoding)
    back = read_cloud(tmp_path / "f.pcd")
    np.testing.assert_array_equal(back.points_m, xyz)
    if encoding != Encoding.ASCII:  # pypcd4's ASCII writer prints packed colors as 0.0000000000
        np.testing.assert_array_equal(back.colors_rgb, colors)
    assert set(back.fields) == {"normal_x", "normal_y", "normal_z", "label", "sig"}
    np.testing.assert_array_equal(back.fields["normal_y"], normals[:, 1])
    assert back.fields["label"].dtype == np.uint16
    np.testing.assert_array_equal(back.fields["label"], label)
    np.testing.assert_array_equal(back.fields["sig"], signature)
    with pytest.raises(ValueError, match="read-only"):
        back.fields["label"][0] = 1
    with pytest.raises(TypeError):
        back.fields["new"] = label  # type: ignore[index]


def test_pcd_color_conventions(tmp_path):
    # rgba as uint32 (alpha in the top byte); ASCII rgb as PCL writes it (the packed integer) or
    # as a float32 bit pattern, which other writers print.
    packed = np.array([0xFF102030, 0x00FFFFFF], dtype=np.uint32)
    pc = PointCloud.from_points([np.zeros(2), np.zeros(2), np.zeros(2), packed], ["x", "y", "z", "rgba"],
                                [np.float32, np.float32, np.float32, np.uint32])
    pc.save(tmp_path / "rgba.pcd", encoding=Encoding.BINARY)
    assert read_cloud(tmp_path / "rgba.pcd").colors_rgb.tolist() == [[16, 32, 48], [255, 255, 255]]
    bits = float(np.array([0x00102030], dtype=np.uint32).view(np.float32)[0])
    body = _pcd_header("x y z rgb", "4 4 4 4", "F F F F", 3, "ascii") + (
        f"0 0 0 4278190080\n0 0 0 {0x102030}\n0 0 0 {bits!r}\n".encode()
    )
    (tmp_path / "a.pcd").write_bytes(body)
    assert read_cloud(tmp_path / "a.pcd").colors_rgb.tolist() == [[0, 0, 0], [16, 32, 48], [16, 32, 48]]


def test_ascii_pcd_tolerates_blank_runs_and_single_rows(tmp_path):
    body = _pcd_header("x y z", "4 4 4", "F F F", 2, "ascii") + b"1  2\t3 \r\n nan nan nan\n"
    (tmp_path / "w.pcd").write_bytes(body)
    back = read_cloud(tmp_path / "w.pcd")
    assert back.points_m[0].tolist() == [1.0, 2.0, 3.0]
    assert np.isnan(back.points_m[1]).all()  # non-finite points are kept
    (tmp_path / "one.pcd").write_bytes(_pcd_header("x y z", "4 4 4", "F F F", 1, "ascii") + b"4 5 6\n")
    assert read_cloud(tmp_path / "one.pcd").points_m.tolist() == [[4.0, 5.0, 6.0]]


def test_organised_pcd_keeps_layout_and_nan(tmp_path):
    points = np.arange(36, dtype=np.float32).reshape(12, 3)
    points[5] = np.nan
    pc = PointCloud.from_points(points, ["x", "y", "z"], [np.float32] * 3)
    pc.metadata = pc.metadata.derive(width=4, height=3)
    pc.save(tmp_path / "o.pcd", encoding=Encoding.BINARY)
    back = read_cloud(tmp_path / "o.pcd")
    assert (back.width, back.height) == (4, 3)
    np.testing.assert_array_equal(back.points_m, points)


def test_empty_pcd_is_an_empty_cloud(tmp_path):
    for encoding in ("binary", "ascii", "binary_compressed"):
        back = read_cloud(write_cloud(tmp_path / f"e_{encoding}.pcd", np.empty((0, 3)), encoding=encoding))
        assert back.points_m.shape == (0, 3)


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


def test_cloud_is_frozen_and_read_only(tmp_path, cloud):
    back = read_cloud(write_cloud(tmp_path / "c.pcd", cloud[0], colors_rgb=cloud[1]))
    with pytest.raises(dataclasses.FrozenInstanceError):
        back.width = 3  # type: ignore[misc]
    for array in (back.points_m, back.colors_rgb):
        with pytest.raises(ValueError, match="read-only"):
            array[0, 0] = 0
    with pytest.raises(InputError, match=r"expected points as an \(n, 3\) array"):
        Cloud(points_m=np.zeros((2, 2)), colors_rgb=None, fields={}, width=2, height=1)


# --------------------------------------------------------------------------- damaged files


def _assert_format_error(path: Path, pattern: str, **kwargs) -> None:
    with pytest.raises(CloudFormatError, match=pattern) as info:
        read_cloud(path, **kwargs)
    assert str(path) in str(info.value)


def test_missing_file_and_unknown_extension(tmp_path):
    _assert_format_error(tmp_path / "none.pcd", "no such file")
    (tmp_path / "c.las").write_bytes(b"LASF")
    _assert_format_error(tmp_path / "c.las", r"unknown extension '.las'; expected one of .pcd")
    assert set(READ_EXTENSIONS) == {".pcd", ".ply", ".npy", ".npz", ".xyz", ".txt"}


def test_truncated_ascii_pcd_names_the_counts(tmp_path):
    path = tmp_path / "cloud.pcd"
    rows = b"".join(b"%d 0 0\n" % i for i in range(733))
    path.write_bytes(_pcd_header("x y z", "4 4 4", "F F F", 1000, "ascii") + rows)
    _assert_format_error(path, "cloud.pcd: truncated: header declares 1000 points, file holds 733")


def _compressible() -> np.ndarray:
    return np.stack(np.meshgrid(np.arange(8.0), np.arange(8.0), np.arange(4.0)), axis=-1).reshape(-1, 3) / 100


def test_truncated_binary_pcds(tmp_path, cloud):
    for encoding in ("binary", "binary_compressed"):
        path = write_cloud(tmp_path / f"{encoding}.pcd", _compressible(), encoding=encoding)
        assert f"DATA {encoding}\n".encode() in path.read_bytes()
        whole = path.read_bytes()
        path.write_bytes(whole[: len(whole) - 100])
        _assert_format_error(path, "truncated: ")
    path = tmp_path / "binary.pcd"
    path.write_bytes(_pcd_header("x y z", "4 4 4", "F F F", 10, "binary") + b"\0" * (12 * 7 + 5))
    _assert_format_error(path, "truncated: header declares 10 points, file holds 7")


def test_corrupt_compressed_block(tmp_path):
    path = write_cloud(tmp_path / "c.pcd", _compressible(), encoding="binary_compressed")
    whole = bytearray(path.read_bytes())
    start = whole.index(b"DATA binary_compressed\n") + len(b"DATA binary_compressed\n")
    compressed, _ = struct.unpack("<II", whole[start : start + 8])
    whole[start + 4 : start + 8] = struct.pack("<I", 5)  # wrong uncompressed size
    path.write_bytes(bytes(whole))
    _assert_format_error(path, "compressed block holds 5 bytes")
    whole[start + 4 : start + 8] = struct.pack("<I", 256 * 12)
    whole[start + 8 : start + 8 + compressed] = b"\xff" * compressed  # garbage payload
    path.write_bytes(bytes(whole))
    _assert_format_error(path, "malformed")


@pytest.mark.parametrize(
    ("content", "pattern"),
    [
        (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\n", "bad header: no DATA line"),
        (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nHELLO 3\nPOINTS 1\nDATA ascii\n1 2 3\n",
         "bad header: expected a PCD header key, got 'HELLO 3'"),
        (b"FIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n",
         "bad header: expected 3 SIZE entries"),
        (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 2\nPOINTS 3\nDATA ascii\n",
         r"WIDTH x HEIGHT = 2 x 2 but POINTS 3"),
        (b"FIELDS x y\nSIZE 4 4\nTYPE F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2\n", "no field z"),
        (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F Q\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n", "bad header: type"),
        (b"FIELDS x y z\nSIZE 4 4 3\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n", "bad header"),
        (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 2 3\n", "bad header: missing POINTS"),
        (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH one\nPOINTS 1\nDATA ascii\n1 2 3\n", "bad header"),
        (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA lzma\n1 2 3\n", "bad header: data"),
        (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nVIEWPOINT 0 0 0\nPOINTS 1\nDATA ascii\n1 2 3\n",
         "expected 7 VIEWPOINT values, got 3"),
        (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nVIEWPOINT 0 0 0 0 0 0 0\nPOINTS 1\n"
         b"DATA ascii\n1 2 3\n", "non-zero quaternion"),
        (b"FIELDS x y z rgb\nSIZE 4 4 4 8\nTYPE F F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3 4\n",
         "expected field 'rgb' as one 4-byte value"),
        (b"\x89\xff\x00binary junk\n", "bad header: non-text bytes"),
        (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nPOINTS 2\nDATA ascii\n1 2 3\n4 5 six\n",
         "malformed data .*could not convert string 'six'"),
        (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nPOINTS 2\nDATA ascii\n1 2 3\n4 5\n",
         "malformed data"),
        (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n4 5 6\n",
         "malformed: header declares 1 points, file holds 2"),
        (b"FIELDS x y z i\nSIZE 4 4 4 4\nTYPE F F F U\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3 -4\n",
         "malformed data"),
    ],
)
def test_malformed_pcd(tmp_path, content, pattern):
    path = tmp_path / "bad.pcd"
    path.write_bytes(content)
    _assert_format_error(path, pattern)


def test_damaged_ply(tmp_path, cloud):
    path = write_cloud(tmp_path / "binary.ply", cloud[0], encoding="binary")
    whole = path.read_bytes()
    path.write_bytes(whole[: len(whole) - 12 * 50 - 5])
    _assert_format_error(path, "truncated: header declares 257 vertex entries, file holds 206")
    path = write_cloud(tmp_path / "ascii.ply", cloud[0], encoding="ascii")
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(b"".join(lines[:-57]))
    _assert_format_error(path, "truncated: header declares 257 vertex entries, file holds 200")
    path.write_bytes(b"".join(lines[:-57]) + lines[-57][:10])
    _assert_format_error(path, "row 200: property '.': early end-of-line")
    path = tmp_path / "bad.ply"
    path.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n")
    _assert_format_error(path, "expected vertex properties x, y, z, got x")
    path.write_bytes(b"ply\nformat ascii 1.0\nelement point 1\nproperty float x\nend_header\n1\n")
    _assert_format_error(path, "expected a 'vertex' element, got \\['point'\\]")
    path.write_bytes(b"not a ply at all\n")
    _assert_format_error(path, "malformed")
    path.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                     b"property float z\nend_header\n1 2 zero\n")
    _assert_format_error(path, "malformed input")
    path.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                     b"property float z\nproperty float red\nproperty float green\nproperty float blue\n"
                     b"end_header\n1 2 3 0.5 0.5 0.5\n")
    _assert_format_error(path, "expected red/green/blue as integers 0-255, got 0.5")


def test_damaged_numpy_files(tmp_path):
    np.save(tmp_path / "four.npy", np.zeros((5, 4)))
    _assert_format_error(
        tmp_path / "four.npy", r"expected 3 columns \(x y z\) or 6 \(x y z r g b\), got shape \(5, 4\)"
    )
    np.save(tmp_path / "text.npy", np.array([["a", "b", "c"]]))
    _assert_format_error(tmp_path / "text.npy", "expected numeric array, got dtype <U1")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    _assert_format_error(tmp_path / "obj.npy", "malformed")
    np.save(tmp_path / "color.npy", np.column_stack([np.zeros((2, 3)), [[1, 2, 300], [0, 0, 0]]]))
    _assert_format_error(tmp_path / "color.npy", "expected columns r g b as integers 0-255, got 300")
    whole = (tmp_path / "four.npy").read_bytes()
    (tmp_path / "cut.npy").write_bytes(whole[:-20])
    _assert_format_error(tmp_path / "cut.npy", "malformed")
    np.savez(tmp_path / "nopoints.npz", xyz=np.zeros((2, 3)))
    _assert_format_error(tmp_path / "nopoints.npz", r"expected key 'points', got \['xyz'\]")
    np.savez(tmp_path / "shape.npz", points=np.zeros((2, 3)), colors=np.zeros((3, 3), dtype=np.uint8))
    _assert_format_error(tmp_path / "shape.npz", r"expected 'colors' of shape \(2, 3\), got \(3, 3\)")
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 not really a zip")
    _assert_format_error(tmp_path / "junk.npz", "malformed")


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
    _assert_format_error(path, pattern)


# --------------------------------------------------------------------------- writing


def test_write_rejects_bad_arguments(tmp_path, cloud):
    points, colors = cloud
    with pytest.raises(InputError, match=r"expected points as a numeric \(n, 3\) array, got shape \(5, 2\)"):
        write_cloud(tmp_path / "a.pcd", np.zeros((5, 2)))
    with pytest.raises(InputError, match=r"expected colors as an \(257, 3\) uint8 array"):
        write_cloud(tmp_path / "a.pcd", points, colors_rgb=colors.astype(np.int64))
    with pytest.raises(InputError, match=r"expected encoding in \['binary', 'ascii'\] for .ply"):
        write_cloud(tmp_path / "a.ply", points, encoding="binary_compressed")
    with pytest.raises(CloudFormatError, match="unknown extension '.xyz' for writing"):
        write_cloud(tmp_path / "a.xyz", points)
    with pytest.raises(CloudFormatError, match="cannot write"):
        write_cloud(tmp_path / "missing" / "a.pcd", points)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("suffix", "target"), [(".ply", (plyfile.PlyData, "write")), (".pcd", (PointCloud, "save"))]
)
def test_failed_write_leaves_no_partial_file(tmp_path, monkeypatch, cloud, suffix, target):
    points, _ = cloud
    path = write_cloud(tmp_path / f"c{suffix}", points)
    before = path.read_bytes()

    def fail_midway(self, stream, *args, **kwargs):
        stream.write(b"half a header")
        raise OSError("No space left on device")

    monkeypatch.setattr(*target, fail_midway)
    with pytest.raises(CloudFormatError, match="cannot write: No space left on device"):
        write_cloud(path, points[:10])
    with pytest.raises(CloudFormatError, match="cannot write"):
        write_cloud(tmp_path / f"new{suffix}", points)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporary or partial files
    assert path.read_bytes() == before


def test_written_file_respects_umask(tmp_path, cloud):
    umask = os.umask(0o022)
    try:
        path = write_cloud(tmp_path / "c.pcd", cloud[0])
    finally:
        os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o644


def test_binary_pcd_with_trailing_bytes_is_rejected(tmp_path: Path) -> None:
    path = write_cloud(tmp_path / "c.pcd", np.random.default_rng(0).random((10, 3)), encoding="binary")
    path.write_bytes(path.read_bytes() + b"\x00\x01\x02")
    with pytest.raises(CloudFormatError, match="bytes of point data"):
        read_cloud(path)


def test_ragged_points_are_an_input_error() -> None:
    with pytest.raises(InputError, match="ragged"):
        Cloud(points_m=[[0, 0, 0], [1, 2]], colors_rgb=None, fields={}, width=2, height=1)
