"""Damaged and hostile cloud files: each ends in a CloudFormatError naming the file and the problem,
before anything the header asks for is allocated; valid files with NaN or inf stay readable."""

from __future__ import annotations

import io
import struct
import tracemalloc
import zipfile
import zlib

import numpy as np
import pytest
from tests.io.helpers import assert_format_error, pcd_header

from affordgrasp.errors import CloudFormatError
from affordgrasp.io.clouds import MAX_COORDINATE_M, read_cloud, write_cloud
from affordgrasp.io.images import MAX_IMAGE_PIXELS, load_image_array

_PLY_XYZ = b"property float x\nproperty float y\nproperty float z\n"


def _assert_small_peak(path, pattern, limit_bytes=64 << 20):
    """The error comes before any allocation of the size the header claims."""
    tracemalloc.start()
    try:
        assert_format_error(path, pattern)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < limit_bytes, peak


def _lzf_pcd(points: np.ndarray, block: bytes, compressed_size: int, uncompressed_size: int) -> bytes:
    return (pcd_header("x y z", "4 4 4", "F F F", len(points), "binary_compressed")
            + struct.pack("<II", compressed_size, uncompressed_size) + block)


def _column_major(points: np.ndarray) -> bytes:
    return np.ascontiguousarray(points.astype(np.float32).T).tobytes()


# --------------------------------------------------------------------------- PCD


def test_corrupt_lzf_block_is_a_format_error(tmp_path):
    import lzf

    points = (np.arange(3000, dtype=np.float32) // 7).reshape(1000, 3)
    block = lzf.compress(_column_major(points))
    path = tmp_path / "c.pcd"
    # Cut by 3 bytes, the block decodes to 2 bytes too few; cut by 1, the decoder rejects it.
    for cut in (3, 1):
        path.write_bytes(_lzf_pcd(points, block[:-cut], len(block) - cut, 12000))
        assert_format_error(path, "malformed: corrupt compressed block")
    path.write_bytes(_lzf_pcd(points, block, len(block), 12000))
    np.testing.assert_array_equal(read_cloud(path).points_m, points)


def test_compressed_pcd_with_trailing_bytes_or_data_for_zero_points(tmp_path):
    points = (np.arange(3000, dtype=np.float32) // 7).reshape(1000, 3)
    import lzf

    block = lzf.compress(_column_major(points))
    path = tmp_path / "t.pcd"
    path.write_bytes(_lzf_pcd(points, block + b"\0" * 16, len(block), 12000))
    assert_format_error(path, f"malformed: 16 bytes after the compressed block of {len(block)} bytes")
    path.write_bytes(pcd_header("x y z", "4 4 4", "F F F", 0, "binary_compressed")
                     + struct.pack("<II", len(block), 12000) + block)
    assert_format_error(path, "malformed: header declares 0 points, file holds")
    path.write_bytes(pcd_header("x y z", "4 4 4", "F F F", 0, "binary") + b"\0" * 12)
    assert_format_error(path, "malformed: header declares 0 points, file holds 1")


def test_compressed_block_cannot_claim_more_than_lzf_expands(tmp_path):
    n = 100_000_000  # 1.2 GB uncompressed, from a 10-byte block
    path = tmp_path / "bomb.pcd"
    path.write_bytes(pcd_header("x y z", "4 4 4", "F F F", n, "binary_compressed")
                     + struct.pack("<II", 10, 12 * n) + b"\0" * 10)
    _assert_small_peak(path, "a compressed block of 10 bytes cannot hold 1200000000 bytes")


def test_pcd_count_is_bounded_before_the_layout_is_built(tmp_path):
    path = tmp_path / "count.pcd"
    path.write_bytes(b"FIELDS x y z h\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1000000000\nWIDTH 1\n"
                     b"POINTS 1\nDATA binary\n" + b"\0" * 64)
    _assert_small_peak(path, "expected at most 65536 values per point .*got 1000000003")
    path.write_bytes(b"FIELDS x y z h\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 0\nWIDTH 1\n"
                     b"POINTS 1\nDATA ascii\n1 2 3\n")
    assert_format_error(path, "expected COUNT entries as positive integers, got '1 1 1 0'")
    path.write_bytes(b"FIELDS x y z h\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 33\nWIDTH 1\n"
                     b"POINTS 1\nDATA ascii\n1 2 3" + b" 0.5" * 33 + b"\n")
    assert read_cloud(path).fields["h"].shape == (1, 33)  # a descriptor field (as FPFH) still reads


@pytest.mark.parametrize(
    ("viewpoint", "pattern"),
    [
        (b"0 0 0 1e-300 0 0 0", "expected the VIEWPOINT quaternion qw qx qy qz of unit norm, got norm 0"),
        (b"0 0 0 2 0 0 0", "of unit norm, got norm 2"),
        (b"0 0 0 1e300 1e300 0 0", "of unit norm, got norm inf"),
        (b"1e300 1e300 1e300 1 0 0 0", r"expected the VIEWPOINT translation within 1e\+06 m"),
        (b"0 0 nan 1 0 0 0", "finite, non-zero quaternion"),
    ],
)
def test_absurd_viewpoints_are_refused(tmp_path, viewpoint, pattern):
    path = tmp_path / "v.pcd"
    path.write_bytes(pcd_header("x y z", "4 4 4", "F F F", 1, "ascii").replace(
        b"VIEWPOINT 0 0 0 1 0 0 0", b"VIEWPOINT " + viewpoint) + b"1 2 3\n")
    assert_format_error(path, pattern)


def test_nearly_unit_viewpoint_quaternion_is_normalised(tmp_path):
    path = tmp_path / "v.pcd"
    path.write_bytes(pcd_header("x y z", "4 4 4", "F F F", 1, "ascii").replace(
        b"VIEWPOINT 0 0 0 1 0 0 0", b"VIEWPOINT 0 0 0 0.7071 0 0 0.7071") + b"1 2 3\n")
    rotation = read_cloud(path).sensor2cloud[:3, :3]
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(rotation, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


def test_ascii_pcd_cut_mid_number_is_truncated(tmp_path):
    rows = b"".join(b"0.%03d 0.5 0.25\n" % i for i in range(10))
    path = tmp_path / "cut.pcd"
    # 10 rows declared, 10 present, the last cut inside its last number: "0.25" became "0.2".
    path.write_bytes(pcd_header("x y z", "4 4 4", "F F F", 10, "ascii") + rows[:-2])
    assert_format_error(path, "truncated: the last data row '0.009 0.5 0.2' does not end in a newline")
    path.write_bytes(pcd_header("x y z", "4 4 4", "F F F", 10, "ascii") + rows + b"# end of scan")
    assert len(read_cloud(path)) == 10  # a last comment line needs no newline
    path.write_bytes(pcd_header("x y z", "4 4 4", "F F F", 10, "ascii") + rows + b"  \n\n")
    assert len(read_cloud(path)) == 10


def test_absurd_coordinates_are_refused_and_non_finite_ones_kept(tmp_path):
    body = pcd_header("x y z", "4 4 4", "F F F", 3, "binary")
    path = tmp_path / "big.pcd"
    path.write_bytes(body + np.array([[0, 0, 0], [1, 2, 5e22], [0, 0, 0]], np.float32).tobytes())
    assert_format_error(path, r"expected coordinates within 1e\+06 m, got \[1.0, 2.0, 4.9\d*e\+22\] at point 1")
    path.write_bytes(body + np.array([[np.nan, 0, 0], [np.inf, -np.inf, 0], [0, 0, 1]], np.float32).tobytes())
    back = read_cloud(path)
    assert np.isnan(back.points_m[0, 0]) and np.isposinf(back.points_m[1, 0]) and np.isneginf(back.points_m[1, 1])
    # The limit is in metres: 2000 km is refused in millimetres as in metres.
    (tmp_path / "mm.xyz").write_text(f"{2e9} 0 0\n")
    assert_format_error(tmp_path / "mm.xyz", "expected coordinates within", units="mm")
    (tmp_path / "ok.xyz").write_text(f"{MAX_COORDINATE_M * 1000} 0 0\n")
    assert read_cloud(tmp_path / "ok.xyz", units="mm").points_m[0, 0] == MAX_COORDINATE_M


# --------------------------------------------------------------------------- PLY


def _ply(fmt: str, count: str | int, body: bytes, extra_header: bytes = b"") -> bytes:
    return (f"ply\nformat {fmt} 1.0\nelement vertex {count}\n".encode() + _PLY_XYZ + extra_header
            + b"end_header\n" + body)


@pytest.mark.parametrize("count", [2**64, 2**31, 10**12])
@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
def test_ply_count_beyond_the_file_is_refused_up_front(tmp_path, fmt, count):
    body = b"1 2 3\n" * 4 if fmt == "ascii" else np.zeros((4, 3), "<f4").tobytes()
    path = tmp_path / "huge.ply"
    path.write_bytes(_ply(fmt, count, body))
    _assert_small_peak(path, f"truncated: header declares {count} vertex entries, file holds")


def test_negative_ply_count_is_refused(tmp_path):
    path = tmp_path / "neg.ply"
    path.write_bytes(_ply("binary_big_endian", -400, np.zeros((4, 3), ">f4").tobytes()))
    assert_format_error(path, "expected a count >= 0 for element 'vertex', got -400")


def test_ply_holding_more_than_declared_is_refused(tmp_path):
    points = np.arange(12, dtype="<f4").reshape(4, 3)
    path = tmp_path / "more.ply"
    path.write_bytes(_ply("binary_little_endian", 3, points.tobytes()))
    assert_format_error(path, r"malformed: 12 bytes after the entries the header declares \(3 vertex;")
    path.write_bytes(_ply("ascii", 3, b"0 1 2\n3 4 5\n6 7 8\n9 10 11\n"))
    assert_format_error(path, r"malformed: 1 more rows than the header declares \(3 vertex\)")
    path.write_bytes(_ply("ascii", 4, b"0 1 2\n3 4 5\n6 7 8\n9 10 11\n\n"))
    np.testing.assert_array_equal(read_cloud(path).points_m, points)  # a trailing blank line is fine


def test_ascii_ply_cut_mid_number_is_truncated(tmp_path):
    path = tmp_path / "cut.ply"
    path.write_bytes(_ply("ascii", 2, b"0 1 2\n3 4 5.25"[:-1]))
    assert_format_error(path, r"truncated: the last row '3 4 5.2' does not end in a newline")


def test_corrupted_list_length_is_a_format_error(tmp_path):
    faces = b"element face 1\nproperty list uchar int vertex_indices\n"
    path = tmp_path / "list.ply"
    path.write_bytes(_ply("ascii", 3, b"0 0 0\n1 0 0\n0 1 0\n116179943084717 0 1 2\n", faces))
    assert_format_error(path, "malformed: .*out of bounds for uint8")
    path.write_bytes(_ply("ascii", 3, b"0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", faces))
    assert len(read_cloud(path)) == 3


def test_ascii_data_relabelled_binary_is_refused(tmp_path):
    rows = b"".join(b"%.6f %.6f %.6f\n" % tuple(p) for p in np.random.default_rng(1).random((40, 3)))
    path = tmp_path / "relabelled.ply"
    path.write_bytes(_ply("binary_big_endian", 40, rows))
    with pytest.raises(CloudFormatError, match="relabelled.ply: "):
        read_cloud(path)
    # The size declared, so only the bytes give it away: text of numbers, or absurd values.
    path.write_bytes(_ply("binary_big_endian", 40, (rows * 2)[:40 * 12]))
    assert_format_error(path, "the binary data is text .*an ASCII file labelled binary")
    path.write_bytes(_ply("binary_big_endian", 1, b"\x65\x00\x00\x00" * 3))
    assert_format_error(path, "expected coordinates within")


def test_ply_keeps_non_finite_coordinates(tmp_path):
    path = tmp_path / "nan.ply"
    path.write_bytes(_ply("ascii", 2, b"nan 0 0\ninf -inf 1\n"))
    back = read_cloud(path)
    assert np.isnan(back.points_m[0, 0]) and np.isinf(back.points_m[1, :2]).all()


# --------------------------------------------------------------------------- NumPy


def _npy_bytes(array: np.ndarray) -> bytes:
    stream = io.BytesIO()
    np.save(stream, array)
    return stream.getvalue()


def test_npy_header_claiming_terabytes_is_refused_up_front(tmp_path):
    whole = _npy_bytes(np.zeros((400, 3)))
    huge = whole.replace(b"(400, 3)", b"(1099511627776, 3)")
    path = tmp_path / "huge.npy"
    path.write_bytes(huge)
    _assert_small_peak(path, r"truncated: array: header shape \(1099511627776, 3\) of float64 needs "
                             r"26388279066624 bytes, file holds 9\d\d\d")
    path.write_bytes(whole + b"\0" * 8)
    assert_format_error(path, "malformed: array: header shape .* needs 9600 bytes, file holds 9608")


def _zip(members: dict[str, bytes], compression: int = zipfile.ZIP_STORED) -> bytes:
    stream = io.BytesIO()
    with zipfile.ZipFile(stream, "w", compression) as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return stream.getvalue()


def test_npz_member_that_is_not_an_array(tmp_path):
    path = tmp_path / "m.npz"
    path.write_bytes(_zip({"points.npy": b"not an array at all"}))
    assert_format_error(path, "malformed: member 'points.npy': bad .npy header")
    path.write_bytes(_zip({"points.npy": _npy_bytes(np.zeros((2, 3))), "colors.npy": b"\x93NUMPY"}))
    assert_format_error(path, "member 'colors.npy'")
    path.write_bytes(_zip({"points.npy": _npy_bytes(np.zeros((2, 3))), "note.txt": b"anything"}))
    assert len(read_cloud(path)) == 2  # other members are not read


def test_npz_with_corrupt_deflate_stream(tmp_path):
    points = np.random.default_rng(2).random((300, 3))
    whole = bytearray(_zip({"points.npy": _npy_bytes(points)}, zipfile.ZIP_DEFLATED))
    info = zipfile.ZipFile(io.BytesIO(bytes(whole))).getinfo("points.npy")
    start = info.header_offset + 30 + len(info.filename)
    for offset in (start + 2, start + info.compress_size // 2):
        damaged = bytearray(whole)
        damaged[offset:offset + 8] = bytes(b ^ 0x5A for b in damaged[offset:offset + 8])
        (tmp_path / "d.npz").write_bytes(bytes(damaged))
        with pytest.raises(CloudFormatError, match="d.npz: malformed"):
            read_cloud(tmp_path / "d.npz")
    (tmp_path / "d.npz").write_bytes(bytes(whole))
    np.testing.assert_array_equal(read_cloud(tmp_path / "d.npz").points_m, points)


def test_npz_with_damaged_member_header(tmp_path):
    member = _npy_bytes(np.zeros((5, 3)))
    path = tmp_path / "h.npz"
    path.write_bytes(_zip({"points.npy": member.replace(b"'shape': (", b"'shape': ((")}))  # unbalanced
    assert_format_error(path, "member 'points.npy': bad .npy header")
    path.write_bytes(_zip({"points.npy": member.replace(b"'shape': (5, 3)", b"'shape': (-5, 3)")}))
    assert_format_error(path, "negative extent")


def test_npz_member_declaring_more_than_deflate_expands(tmp_path):
    whole = bytearray(_zip({"points.npy": _npy_bytes(np.zeros((5, 3)))}))
    # The central directory's uncompressed size of the stored member, made 4 GB.
    central = whole.rindex(b"PK\x01\x02")
    whole[central + 24:central + 28] = struct.pack("<I", 0xFFFFFFF0)
    path = tmp_path / "bomb.npz"
    path.write_bytes(bytes(whole))
    _assert_small_peak(path, "member 'points.npy' declares 4294967280 bytes from 248 compressed bytes")


# --------------------------------------------------------------------------- images and scale


def _png_header_only(width: int, height: int) -> bytes:
    """A PNG whose header declares width x height greyscale pixels, with one tiny data chunk."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    rows = b"\0" * min(height * (width + 1), 4096)  # each row: a filter byte and its pixels
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")


def test_huge_image_is_refused_from_its_header(tmp_path):
    path = tmp_path / "huge.png"
    # Pillow itself refuses 20,000 x 20,000 on opening; 10,000 x 10,000 it only warns of.
    for side, shown in ((20_000, "400000000 pixels"), (10_000, "10000 x 10000 = 100000000")):
        path.write_bytes(_png_header_only(side, side))
        tracemalloc.start()
        try:
            with pytest.raises(CloudFormatError, match=f"huge.png: expected an image of at most "
                                                       f"{MAX_IMAGE_PIXELS} pixels, got .*{shown}"):
                load_image_array(path)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert peak < 16 << 20
    path.write_bytes(_png_header_only(8, 8))
    assert load_image_array(path).shape == (8, 8)


def test_image_chunk_length_cannot_reserve_gigabytes(tmp_path):
    from PIL import Image

    pixels = np.random.default_rng(4).integers(0, 256, (6, 8, 3), dtype=np.uint8)
    stream = io.BytesIO()
    Image.fromarray(pixels).save(stream, format="PNG")
    data = bytearray(stream.getvalue())
    at = data.index(b"IDAT") - 4
    data[at:at + 4] = struct.pack(">I", 0x79000000)  # the chunk claims 1.9 GiB; Pillow reads "the rest" of it
    (tmp_path / "chunk.png").write_bytes(bytes(data))
    tracemalloc.start()
    try:
        np.testing.assert_array_equal(load_image_array(tmp_path / "chunk.png"), pixels)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 16 << 20


def test_float_image_with_nan_is_refused(tmp_path):
    from PIL import Image

    pixels = np.ones((4, 4), np.float32)
    pixels[1, 2] = np.nan
    Image.fromarray(pixels, mode="F").save(tmp_path / "f.tiff")
    with pytest.raises(CloudFormatError, match="f.tiff: expected finite pixel values"):
        load_image_array(tmp_path / "f.tiff")


@pytest.mark.parametrize(("suffix", "encoding"), [(".pcd", "binary"), (".pcd", "binary_compressed"),
                                                  (".ply", "binary")])
def test_a_million_points_read_back(tmp_path, suffix, encoding):
    points = np.random.default_rng(3).normal(scale=0.5, size=(1_000_000, 3))
    back = read_cloud(write_cloud(tmp_path / f"m{suffix}", points, encoding=encoding))
    np.testing.assert_array_equal(back.points_m, points.astype(np.float32).astype(np.float64))


def test_non_finite_colors_are_refused_without_a_warning(tmp_path):
    for bad in (np.nan, np.inf):
        table = np.zeros((2, 6))
        table[1, 4] = bad
        np.save(tmp_path / "c.npy", table)
        assert_format_error(tmp_path / "c.npy", f"expected columns r g b as integers 0-255, got {bad}")
