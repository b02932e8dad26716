"""Compressed bag chunks: read when intact, refused (never expanded without bound) when not.

ROS 1 bags compress their chunks with bz2 or lz4, MCAP files with zstd or lz4. A chunk states its
uncompressed size; one that expands past it (a decompression bomb), short of it, or not at all
is a CloudFormatError before rosbags expands it in one piece.
"""

from __future__ import annotations

import bz2
import io
import struct
import tracemalloc

import lz4.frame
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from affordgrasp.errors import CloudFormatError
from affordgrasp.ros import _bag_check
from affordgrasp.ros._bag_check import MAX_CHUNK_BYTES, check_bag1, check_mcap
from affordgrasp.ros.bags import read_bag

try:
    from compression import zstd
except ImportError:
    from backports import zstd

CLOUDS = "/camera/points"
BOMB_BYTES = 64 << 20  # what each bomb below expands to, far past the size its chunk states


def _cloud(ts, n=6):
    table = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    table["x"], table["y"], table["z"] = np.arange(n), 1.0, 2.0
    stamp = ts.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0)
    ros1 = "seq" in ts.types["std_msgs/msg/Header"].__dataclass_fields__
    header = ts.types["std_msgs/msg/Header"](**({"seq": 0} if ros1 else {}), stamp=stamp, frame_id="camera")
    field = ts.types["sensor_msgs/msg/PointField"]
    return ts.types["sensor_msgs/msg/PointCloud2"](
        header=header, height=1, width=n, fields=[field(name=a, offset=4 * k, datatype=7, count=1)
                                                  for k, a in enumerate("xyz")],
        is_bigendian=False, point_step=12, row_step=12 * n, data=table.view(np.uint8), is_dense=True)


def _bag1(path, compression, compressor=None):
    """A ROS 1 bag of two clouds in one ``compression`` chunk, compressed by ``compressor`` if given."""
    ts = get_typestore(Stores.ROS1_NOETIC)
    writer = Writer1(path)
    writer.set_compression(Writer1.CompressionFormat[compression.upper()])
    if compressor is not None:
        writer.compressor = compressor
    with writer:
        connection = writer.add_connection(CLOUDS, "sensor_msgs/msg/PointCloud2", typestore=ts)
        for t in (1, 2):
            writer.write(connection, t * 10**9, bytes(ts.serialize_ros1(_cloud(ts), "sensor_msgs/msg/PointCloud2")))
    return path


def _mcap(root, compression, compressor=None):
    """An MCAP file of two clouds in one chunk, compressed ``compression`` by ``compressor``."""
    ts = get_typestore(Stores.ROS2_HUMBLE)
    writer = Writer2(root, version=8, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        writer.storage.compression = compression
        writer.storage.compressor = compressor or {"zstd": zstd.compress, "lz4": lz4.frame.compress}[compression]
        connection = writer.add_connection(CLOUDS, "sensor_msgs/msg/PointCloud2", typestore=ts)
        for t in (1, 2):
            writer.write(connection, t * 10**9, bytes(ts.serialize_cdr(_cloud(ts), "sensor_msgs/msg/PointCloud2")))
    return next(root.glob("*.mcap"))


def _bz2_bomb(data):
    # Concatenated streams: bz2.decompress (what rosbags calls) expands every one of them.
    stream = bz2.compress(bytes(1 << 20), 9)
    return bz2.compress(data, 9) + stream * (BOMB_BYTES >> 20)


BOMBS = {
    "bz2": _bz2_bomb,
    "lz4": lambda data: lz4.frame.compress(data + bytes(BOMB_BYTES)),
    "zstd": lambda data: zstd.compress(data + bytes(BOMB_BYTES)),
}


def _peak_bytes(call):
    tracemalloc.start()
    try:
        call()
    except CloudFormatError as exc:
        error = exc
    else:
        error = None
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return peak, error


@pytest.mark.parametrize("compression", ["bz2", "lz4"])
def test_a_compressed_ros1_bag_reads(tmp_path, compression):
    path = _bag1(tmp_path / "ok.bag", compression)
    assert f"compression={compression}".encode() in path.read_bytes()
    observations = list(read_bag(path, cloud_topic=CLOUDS))
    assert [o.stamp_ns for o in observations] == [10**9, 10**9]
    np.testing.assert_array_equal(observations[1].points_m[:, 0], np.arange(6.0))


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_a_compressed_mcap_file_reads(tmp_path, compression):
    path = _mcap(tmp_path / "ok", compression)
    assert compression.encode() in path.read_bytes()
    observations = list(read_bag(path, cloud_topic=CLOUDS))
    assert len(observations) == 2
    np.testing.assert_array_equal(observations[0].points_m[:, 0], np.arange(6.0))


@pytest.mark.parametrize("compression", ["bz2", "lz4"])
def test_a_ros1_chunk_expanding_past_its_stated_size_is_refused_in_bounded_memory(tmp_path, compression):
    path = _bag1(tmp_path / "bomb.bag", compression, BOMBS[compression])
    peak, error = _peak_bytes(lambda: check_bag1(path))
    assert error is not None and "bomb.bag" in str(error)
    assert f"a {compression} chunk at offset" in str(error) and "expanding past the" in str(error)
    assert peak < 8 << 20, f"the check held {peak} bytes for a chunk expanding to {BOMB_BYTES}"
    with pytest.raises(CloudFormatError, match="expanding past"):
        read_bag(path, cloud_topic=CLOUDS)


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_an_mcap_chunk_expanding_past_its_stated_size_is_refused_in_bounded_memory(tmp_path, compression):
    path = _mcap(tmp_path / "bomb", compression, BOMBS[compression])
    peak, error = _peak_bytes(lambda: check_mcap(path))
    assert error is not None and f"a {compression} chunk at offset" in str(error)
    assert "expanding past the" in str(error)
    assert peak < 8 << 20, f"the check held {peak} bytes for a chunk expanding to {BOMB_BYTES}"
    with pytest.raises(CloudFormatError, match="expanding past"):
        read_bag(path, cloud_topic=CLOUDS)


@pytest.mark.parametrize("compression", ["bz2", "lz4"])
def test_a_ros1_chunk_expanding_short_of_its_stated_size_is_refused(tmp_path, compression):
    compress = {"bz2": lambda data: bz2.compress(data[:-5]), "lz4": lambda data: lz4.frame.compress(data[:-5])}
    path = _bag1(tmp_path / "short.bag", compression, compress[compression])
    with pytest.raises(CloudFormatError, match=rf"{compression} chunk at offset \d+ expanding to (\d+) bytes, "
                                               r"it states \d+"):
        read_bag(path, cloud_topic=CLOUDS)


def _ros1_size_field(data):
    at = data.index(b"size=") + len(b"size=")
    assert struct.unpack_from("<I", data, at - len(b"size=") - 4)[0] == len(b"size=") + 4
    return at


def test_a_ros1_chunk_stating_more_than_the_cap_is_refused_before_expanding(tmp_path):
    data = bytearray(_bag1(tmp_path / "ok.bag", "bz2").read_bytes())
    struct.pack_into("<I", data, _ros1_size_field(data), 2**31)
    path = tmp_path / "huge.bag"
    path.write_bytes(bytes(data))
    with pytest.raises(CloudFormatError, match=rf"huge\.bag.*stating {2**31} uncompressed bytes, "
                                               rf"more than the {MAX_CHUNK_BYTES} read"):
        read_bag(path, cloud_topic=CLOUDS)


def test_the_cap_applies_to_chunks_that_state_their_size_truly(tmp_path, monkeypatch):
    path = _bag1(tmp_path / "ok.bag", "lz4")
    check_bag1(path)
    monkeypatch.setattr(_bag_check, "MAX_CHUNK_BYTES", 100)
    with pytest.raises(CloudFormatError, match="more than the 100 read"):
        check_bag1(path)


def _ros1_chunk_data(data):
    """(start, end) of the compressed bytes of the first chunk of a ROS 1 bag."""
    pos = len(b"#ROSBAG V2.0\n")
    while True:
        (header_len,) = struct.unpack_from("<I", data, pos)
        (data_len,) = struct.unpack_from("<I", data, pos + 4 + header_len)
        if b"op=\x05" in data[pos + 4:pos + 4 + header_len]:
            return pos + 8 + header_len, pos + 8 + header_len + data_len
        pos += 8 + header_len + data_len


@pytest.mark.parametrize("compression", ["bz2", "lz4"])
def test_ros1_chunk_bytes_that_do_not_decompress_are_refused(tmp_path, compression):
    data = bytearray(_bag1(tmp_path / "ok.bag", compression).read_bytes())
    start, _ = _ros1_chunk_data(data)
    data[start + 5] ^= 0x5A  # in the stream's own header (bz2 block magic, lz4 frame descriptor)
    path = tmp_path / "garbled.bag"
    path.write_bytes(bytes(data))
    with pytest.raises(CloudFormatError, match=r"garbled\.bag.*does not decompress"):
        read_bag(path, cloud_topic=CLOUDS)


def _mcap_records(data):
    pos, out = 8, []
    while pos < len(data) - 8:
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        out.append((pos, op, length))
        pos += 9 + length
    return out


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_mcap_chunk_bytes_that_do_not_decompress_are_refused(tmp_path, compression):
    data = bytearray(_mcap(tmp_path / "ok", compression).read_bytes())
    chunk_at, _, length = next(r for r in _mcap_records(data) if r[1] == 0x06)
    start = chunk_at + 9 + 28 + 4 + len(compression) + 8
    assert data[start:start + 4] in (b"\x28\xb5\x2f\xfd", b"\x04\x22\x4d\x18")  # zstd, lz4 frame magic
    data[start + 5] ^= 0x5A  # in the frame header
    path = tmp_path / "garbled.mcap"
    path.write_bytes(bytes(data))
    with pytest.raises(CloudFormatError, match=r"garbled\.mcap.*does not decompress"):
        read_bag(path, cloud_topic=CLOUDS)


def test_an_mcap_chunk_index_disagreeing_with_its_chunk_is_refused(tmp_path):
    data = bytearray(_mcap(tmp_path / "ok", "zstd").read_bytes())
    index_at, _, length = next(r for r in _mcap_records(data) if r[1] == 0x08)
    # The index's uncompressed size is its last field: rosbags would trust it over the chunk's.
    struct.pack_into("<Q", data, index_at + 9 + length - 8, 2**40)
    path = tmp_path / "index.mcap"
    path.write_bytes(bytes(data))
    with pytest.raises(CloudFormatError, match=rf"chunk index at offset {index_at} stating 'zstd' compression "
                                               rf"and {2**40} uncompressed bytes"):
        read_bag(path, cloud_topic=CLOUDS)


ONE_SHOT = {"bz2": bz2.decompress, "zstd": zstd.decompress, "lz4": lz4.frame.decompress}  # what rosbags calls


@settings(max_examples=80, deadline=None, derandomize=True)
@given(compression=st.sampled_from(sorted(ONE_SHOT)), payload=st.binary(max_size=3000), repeat=st.integers(1, 400),
       streams=st.integers(1, 3), delta=st.integers(-3, 3))
def test_expansion_is_accepted_exactly_at_what_rosbags_expands(compression, payload, repeat, streams, delta):
    """Every bz2 or zstd stream of concatenated ones counts, the first lz4 frame only, to the byte."""
    compress = {"bz2": bz2.compress, "zstd": zstd.compress, "lz4": lz4.frame.compress}[compression]
    pieces = np.array_split(np.frombuffer(payload * repeat, np.uint8), streams)
    compressed = b"".join(compress(piece.tobytes()) for piece in pieces)
    expected = len(ONE_SHOT[compression](compressed))
    declared = max(0, expected + delta)
    src = io.BytesIO(b"pad" + compressed)
    try:
        _bag_check._check_expansion(src, 3, len(compressed), compression, declared, 0)
    except _bag_check._Damaged as exc:
        assert declared != expected, exc
        assert f"expanding to {expected} bytes" in str(exc) or "expanding past" in str(exc)
    else:
        assert declared == expected
