"""Damaged ROS 1 bags: lengths and positions past the end are refused before rosbags reads them."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.rosbag1 import Writer as Writer1
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from affordgrasp.errors import CloudFormatError
from affordgrasp.ros._bag_check import MAGIC, check_bag1
from affordgrasp.ros.bags import read_bag

CLOUDS = "/camera/points"


def _cloud_bytes(ts, n=5):
    table = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    table["x"], table["y"], table["z"] = np.arange(n), 1.0, 2.0
    stamp = ts.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0)
    header = ts.types["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="camera")
    field = ts.types["sensor_msgs/msg/PointField"]
    fields = [field(name=a, offset=4 * k, datatype=7, count=1) for k, a in enumerate("xyz")]
    cloud = ts.types["sensor_msgs/msg/PointCloud2"](header=header, height=1, width=n, fields=fields,
                                                     is_bigendian=False, point_step=12, row_step=12 * n,
                                                     data=table.view(np.uint8), is_dense=True)
    return bytes(ts.serialize_ros1(cloud, "sensor_msgs/msg/PointCloud2"))


@pytest.fixture(scope="module")
def bag_bytes(tmp_path_factory):
    ts = get_typestore(Stores.ROS1_NOETIC)
    path = tmp_path_factory.mktemp("bag") / "ok.bag"
    with Writer1(path) as writer:
        connection = writer.add_connection(CLOUDS, "sensor_msgs/msg/PointCloud2", typestore=ts)
        writer.write(connection, 1_000_000_000, _cloud_bytes(ts))
        writer.write(connection, 2_000_000_000, _cloud_bytes(ts))
    return path.read_bytes()


def _records(data):
    """(offset, op, header_len, data_len) of each top-level record of an intact bag."""
    out, pos = [], len(MAGIC)
    while pos < len(data):
        (header_len,) = struct.unpack_from("<I", data, pos)
        header, at, op = data[pos + 4:pos + 4 + header_len], 0, None
        while at < len(header):
            (size,) = struct.unpack_from("<I", header, at)
            name, _, value = header[at + 4:at + 4 + size].partition(b"=")
            op = value[0] if name == b"op" else op
            at += 4 + size
        (data_len,) = struct.unpack_from("<I", data, pos + 4 + header_len)
        out.append((pos, op, header_len, data_len))
        pos += 8 + header_len + data_len
    return out


def _write(tmp_path, data):
    path = tmp_path / "damaged.bag"
    path.write_bytes(bytes(data))
    return path


def test_an_intact_bag_passes_and_reads(bag_bytes, tmp_path):
    path = _write(tmp_path, bag_bytes)
    check_bag1(path)
    observations = list(read_bag(path, cloud_topic=CLOUDS))
    assert [o.stamp_ns for o in observations] == [1_000_000_000, 1_000_000_000]
    np.testing.assert_array_equal(observations[0].points_m[:, 0], np.arange(5.0))


def test_a_record_claiming_4_gib_is_refused_naming_file_and_offset(bag_bytes, tmp_path):
    chunk_at, _, header_len, _ = next(r for r in _records(bag_bytes) if r[1] == 0x05)
    data = bytearray(bag_bytes)
    length_at = chunk_at + 4 + header_len
    struct.pack_into("<I", data, length_at, 0xFFFF_FFF0)
    path = _write(tmp_path, data)
    with pytest.raises(CloudFormatError, match=rf"damaged\.bag.*{4294967280} bytes at offset {length_at}"):
        read_bag(path, cloud_topic=CLOUDS)


def test_a_header_claiming_4_gib_is_refused(bag_bytes, tmp_path):
    data = bytearray(bag_bytes)
    struct.pack_into("<I", data, len(MAGIC), 0xFFFF_FFFF)
    with pytest.raises(CloudFormatError, match=rf"header of 4294967295 bytes at offset {len(MAGIC)}"):
        read_bag(_write(tmp_path, data), cloud_topic=CLOUDS)


def test_a_truncated_chunk_is_refused(bag_bytes, tmp_path):
    chunk_at, _, header_len, data_len = next(r for r in _records(bag_bytes) if r[1] == 0x05)
    cut = chunk_at + 8 + header_len + data_len // 2
    with pytest.raises(CloudFormatError, match=rf"damaged\.bag.*{data_len} bytes at offset "
                                                rf"{chunk_at + 4 + header_len}, past the end"):
        read_bag(_write(tmp_path, bag_bytes[:cut]), cloud_topic=CLOUDS)


def test_an_index_pos_off_a_record_boundary_is_refused(bag_bytes, tmp_path):
    data = bytearray(bag_bytes)
    at = data.index(b"index_pos=") + len(b"index_pos=")
    (index_pos,) = struct.unpack_from("<Q", data, at)
    struct.pack_into("<Q", data, at, index_pos + 3)
    with pytest.raises(CloudFormatError, match=rf"index_pos {index_pos + 3}"):
        read_bag(_write(tmp_path, data), cloud_topic=CLOUDS)


def test_a_chunk_pos_off_a_chunk_is_refused(bag_bytes, tmp_path):
    data = bytearray(bag_bytes)
    at = data.index(b"chunk_pos=") + len(b"chunk_pos=")
    struct.pack_into("<Q", data, at, len(MAGIC))  # the bag header record, not a chunk
    with pytest.raises(CloudFormatError, match=rf"chunk_pos {len(MAGIC)}"):
        read_bag(_write(tmp_path, data), cloud_topic=CLOUDS)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(record=st.integers(0, 100), which=st.sampled_from(["header", "data"]), value=st.integers(0, 2**32 - 1))
def test_any_length_overwritten_reads_or_is_a_cloud_format_error(bag_bytes, tmp_path_factory, record, which, value):
    records = _records(bag_bytes)
    pos, _, header_len, _ = records[record % len(records)]
    data = bytearray(bag_bytes)
    struct.pack_into("<I", data, pos if which == "header" else pos + 4 + header_len, value)
    path = _write(tmp_path_factory.mktemp("fuzz"), data)
    try:
        observations = list(read_bag(path, cloud_topic=CLOUDS))
    except CloudFormatError as exc:
        assert str(path) in str(exc)
    else:
        assert all(o.points_m.shape[1] == 3 for o in observations)


@pytest.fixture(scope="module")
def mcap_bytes(tmp_path_factory):
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    ts = get_typestore(Stores.ROS2_HUMBLE)
    stamp = ts.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0)
    field = ts.types["sensor_msgs/msg/PointField"]
    cloud = ts.types["sensor_msgs/msg/PointCloud2"](
        header=ts.types["std_msgs/msg/Header"](stamp=stamp, frame_id="camera"), height=1, width=1,
        fields=[field(name=a, offset=4 * k, datatype=7, count=1) for k, a in enumerate("xyz")], is_bigendian=False,
        point_step=12, row_step=12, data=np.zeros(12, np.uint8), is_dense=True)
    root = tmp_path_factory.mktemp("mcap") / "bag"
    with Writer2(root, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection(CLOUDS, "sensor_msgs/msg/PointCloud2", typestore=ts)
        writer.write(connection, 1_000_000_000, bytes(ts.serialize_cdr(cloud, "sensor_msgs/msg/PointCloud2")))
    return next(root.glob("*.mcap")).read_bytes()


def test_an_mcap_record_claiming_2_to_the_60_bytes_is_refused(mcap_bytes, tmp_path):
    path = tmp_path / "damaged.mcap"
    path.write_bytes(mcap_bytes)
    assert len(list(read_bag(path, cloud_topic=CLOUDS))) == 1
    data = bytearray(mcap_bytes)
    struct.pack_into("<Q", data, len(b"\x89MCAP0\r\n") + 1, 2**60)  # the header record's length
    path.write_bytes(bytes(data))
    with pytest.raises(CloudFormatError, match=rf"damaged\.mcap.*{2**60} bytes at offset 8, past the end"):
        read_bag(path, cloud_topic=CLOUDS)


def test_an_mcap_chunk_index_overstating_its_chunk_is_refused(mcap_bytes, tmp_path):
    data = bytearray(mcap_bytes)
    pos = 8
    while data[pos] != 0x08:  # the chunk index record
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    body = pos + 9
    (map_len,) = struct.unpack_from("<I", data, body + 32)
    (name_len,) = struct.unpack_from("<I", data, body + 36 + map_len + 8)
    struct.pack_into("<Q", data, body + 36 + map_len + 8 + 4 + name_len, 2**40)
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(data))
    with pytest.raises(CloudFormatError, match=rf"compressed size of {2**40} bytes in the chunk index at offset {pos}"):
        read_bag(path, cloud_topic=CLOUDS)


def test_a_bag_defining_its_cloud_type_without_a_field_skips_the_messages(tmp_path):
    ts = get_typestore(Stores.ROS1_NOETIC)
    msgdef, md5sum = ts.generate_msgdef("sensor_msgs/msg/PointCloud2")
    renamed = msgdef.replace("PointField[] fields", "PointField[] fieldz")
    assert renamed != msgdef
    own = get_typestore(Stores.EMPTY)  # the md5sum rosbags checks against the bag's own definition
    own.register(get_types_from_msg(renamed, "sensor_msgs/msg/PointCloud2"))
    _, md5sum = own.generate_msgdef("sensor_msgs/msg/PointCloud2")
    path = tmp_path / "renamed.bag"
    with Writer1(path) as writer:
        connection = writer.add_connection(CLOUDS, "sensor_msgs/msg/PointCloud2", msgdef=renamed, md5sum=md5sum)
        writer.write(connection, 1_000_000_000, _cloud_bytes(ts))
    result = read_bag(path, cloud_topic=CLOUDS)
    assert list(result) == []
    assert [s.index for s in result.skipped] == [0]
    assert "without fields" in result.skipped[0].reason
