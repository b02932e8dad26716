"""PCD files: every field kept, color conventions, layout, and damaged headers and payloads."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from pypcd4 import Encoding, MetaData, PointCloud
from tests.io.helpers import assert_format_error, pcd_header

from affordgrasp.errors import CloudFormatError
from affordgrasp.io.clouds import read_cloud, write_cloud

DATA = Path(__file__).parent / "data"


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
    body = pcd_header("x y z rgb", "4 4 4 4", "F F F F", 3, "ascii") + (
        f"0 0 0 4278190080\n0 0 0 {0x102030}\n0 0 0 {bits!r}\n".encode()
    )
    (tmp_path / "a.pcd").write_bytes(body)
    assert read_cloud(tmp_path / "a.pcd").colors_rgb.tolist() == [[0, 0, 0], [16, 32, 48], [16, 32, 48]]


def test_ascii_pcd_tolerates_blank_runs_and_single_rows(tmp_path):
    body = pcd_header("x y z", "4 4 4", "F F F", 2, "ascii") + b"1  2\t3 \r\n nan nan nan\n"
    (tmp_path / "w.pcd").write_bytes(body)
    back = read_cloud(tmp_path / "w.pcd")
    assert back.points_m[0].tolist() == [1.0, 2.0, 3.0]
    assert np.isnan(back.points_m[1]).all()  # non-finite points are kept
    (tmp_path / "one.pcd").write_bytes(pcd_header("x y z", "4 4 4", "F F F", 1, "ascii") + b"4 5 6\n")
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


def test_truncated_ascii_pcd_names_the_counts(tmp_path):
    path = tmp_path / "cloud.pcd"
    rows = b"".join(b"%d 0 0\n" % i for i in range(733))
    path.write_bytes(pcd_header("x y z", "4 4 4", "F F F", 1000, "ascii") + rows)
    assert_format_error(path, "cloud.pcd: truncated: header declares 1000 points, file holds 733")


def _compressible() -> np.ndarray:
    return np.stack(np.meshgrid(np.arange(8.0), np.arange(8.0), np.arange(4.0)), axis=-1).reshape(-1, 3) / 100


def test_truncated_binary_pcds(tmp_path, cloud):
    for encoding in ("binary", "binary_compressed"):
        path = write_cloud(tmp_path / f"{encoding}.pcd", _compressible(), encoding=encoding)
        assert f"DATA {encoding}\n".encode() in path.read_bytes()
        whole = path.read_bytes()
        path.write_bytes(whole[: len(whole) - 100])
        assert_format_error(path, "truncated: ")
    path = tmp_path / "binary.pcd"
    path.write_bytes(pcd_header("x y z", "4 4 4", "F F F", 10, "binary") + b"\0" * (12 * 7 + 5))
    assert_format_error(path, "truncated: header declares 10 points, file holds 7")


def test_corrupt_compressed_block(tmp_path):
    path = write_cloud(tmp_path / "c.pcd", _compressible(), encoding="binary_compressed")
    whole = bytearray(path.read_bytes())
    start = whole.index(b"DATA binary_compressed\n") + len(b"DATA binary_compressed\n")
    compressed, _ = struct.unpack("<II", whole[start : start + 8])
    whole[start + 4 : start + 8] = struct.pack("<I", 5)  # wrong uncompressed size
    path.write_bytes(bytes(whole))
    assert_format_error(path, "compressed block holds 5 bytes")
    whole[start + 4 : start + 8] = struct.pack("<I", 256 * 12)
    whole[start + 8 : start + 8 + compressed] = b"\xff" * compressed  # garbage payload
    path.write_bytes(bytes(whole))
    assert_format_error(path, "malformed")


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
    assert_format_error(path, pattern)


def test_binary_pcd_with_trailing_bytes_is_rejected(tmp_path: Path) -> None:
    path = write_cloud(tmp_path / "c.pcd", np.random.default_rng(0).random((10, 3)), encoding="binary")
    path.write_bytes(path.read_bytes() + b"\x00\x01\x02")
    with pytest.raises(CloudFormatError, match="bytes of point data"):
        read_cloud(path)
