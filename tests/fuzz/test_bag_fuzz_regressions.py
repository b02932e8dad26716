"""Bags the fuzzer broke: each case of ``scripts/fuzz_readers.py --seed 1`` that once escaped.

lz4 raised ``RuntimeError`` and zstd ``ZstdError`` out of rosbags for a chunk that does not
decompress; a format line rosbags accepts but the check did not know (``#ROSBAG V2W0``), and an
MCAP file cut before its closing magic, let a damaged length through to rosbags, which then
asked for gigabytes. All now end in a CloudFormatError from the check before rosbags reads.
"""

from __future__ import annotations

import struct

import pytest

from affordgrasp.errors import CloudFormatError
from affordgrasp.ros.bags import read_bag
from tests.fuzz.targets import _CLOUD_TOPIC, _IMAGE_TOPIC, TARGETS, _bag_file, _mcap_file

# (target, case index of seed 1, the exception that escaped before).
ESCAPED = [
    ("ros_bag_compressed", 272, "RuntimeError: LZ4F_decompress failed (ERROR_decompressionFailed)"),
    ("ros_bag_compressed", 488, "RuntimeError: LZ4F_getFrameInfo failed (ERROR_headerChecksum_invalid)"),
    ("ros_bag_compressed", 580, "RuntimeError: LZ4F_decompress failed (ERROR_decompressionFailed)"),
    ("ros2_mcap", 104, "ZstdError: Data corruption detected"),
]


@pytest.mark.parametrize("name, index, escaped", ESCAPED, ids=[f"{n}-{k}" for n, k, _ in ESCAPED])
def test_a_chunk_that_does_not_decompress_is_a_cloud_format_error(tmp_path, name, index, escaped):
    target = TARGETS[name]
    data, steps = target.case(1, index)
    path = target.write(data, tmp_path)
    with pytest.raises(CloudFormatError, match=rf"{path.name}.*does not decompress") as caught:
        target.load(path)
    assert "chunk at offset" in str(caught.value), (steps, escaped)



# (target, case index of seed 1): a damaged length the check did not see, a MemoryError under the cap.
UNCHECKED = [("ros_bag_compressed", 1647, r"record header of \d+ bytes at offset \d+, past the end"),
             ("ros2_mcap", 2065, "without its closing magic")]


@pytest.mark.parametrize("name, index, message", UNCHECKED, ids=[f"{n}-{k}" for n, k, _ in UNCHECKED])
def test_a_damaged_length_rosbags_would_allocate_is_refused(tmp_path, name, index, message):
    target = TARGETS[name]
    data, _ = target.case(1, index)
    path = target.write(data, tmp_path)
    with pytest.raises(CloudFormatError, match=rf"{path.name}.*{message}"):
        target.load(path)


# Lines of the length of the true one, so the offsets the bag holds stay right.
@pytest.mark.parametrize("line", [b"#ROSBAG V2W0\n", b"#ROSBAG V2\x000\n", b"#ROSBAG V2 0\n"])
def test_every_format_line_rosbags_opens_is_checked(tmp_path, line):
    data = _bag_file()
    assert data.startswith(b"#ROSBAG V2.0\n")
    renamed = line + data[len(b"#ROSBAG V2.0\n"):]
    path = tmp_path / "renamed.bag"
    path.write_bytes(renamed)
    assert len(list(read_bag(path, cloud_topic=_CLOUD_TOPIC, image_topic=_IMAGE_TOPIC))) == 1  # rosbags reads it
    damaged = bytearray(renamed)
    struct.pack_into("<I", damaged, len(line), 0xFFFF_FFF0)  # the bag header record's header length
    path.write_bytes(bytes(damaged))
    with pytest.raises(CloudFormatError, match=rf"header of {0xFFFF_FFF0} bytes at offset {len(line)}"):
        read_bag(path, cloud_topic=_CLOUD_TOPIC)


def test_an_endless_format_line_is_refused(tmp_path):
    path = tmp_path / "endless.bag"
    path.write_bytes(b"#ROSBAG V" + b"0" * 5000 + b"2.0\n" + _bag_file()[len(b"#ROSBAG V2.0\n"):])
    with pytest.raises(CloudFormatError, match="format line without its end"):
        read_bag(path, cloud_topic=_CLOUD_TOPIC)


@pytest.mark.parametrize("zstd_chunks", [False, True], ids=["plain", "zstd"])
def test_an_mcap_file_cut_before_its_closing_magic_is_refused(tmp_path, zstd_chunks):
    data = bytearray(_mcap_file(zstd_chunks))
    struct.pack_into("<Q", data, 9, 2**40)  # the header record's length
    path = tmp_path / "cut.mcap"
    path.write_bytes(bytes(data[:len(data) // 2]))
    with pytest.raises(CloudFormatError, match=r"cut\.mcap.*without its closing magic"):
        read_bag(path, cloud_topic=_CLOUD_TOPIC)


def test_an_mcap_file_under_another_name_in_a_bag_directory_is_checked(tmp_path):
    """rosbags opens the storage file the metadata names as the plugin it names, whatever its suffix."""
    import yaml

    data = bytearray(_mcap_file(False))
    root = tmp_path / "bag"
    root.mkdir()
    (root / "data.bin").write_bytes(bytes(data))
    metadata = {"rosbag2_bagfile_information": {
        "version": 8, "storage_identifier": "mcap", "relative_file_paths": ["data.bin"],
        "duration": {"nanoseconds": 0}, "starting_time": {"nanoseconds_since_epoch": 10**9}, "message_count": 2,
        "topics_with_message_count": [
            {"topic_metadata": {"name": topic, "type": msgtype, "serialization_format": "cdr",
                                "offered_qos_profiles": ""}, "message_count": 1}
            for topic, msgtype in [(_CLOUD_TOPIC, "sensor_msgs/msg/PointCloud2"),
                                   (_IMAGE_TOPIC, "sensor_msgs/msg/Image")]],
        "compression_format": "", "compression_mode": ""}}
    (root / "metadata.yaml").write_text(yaml.safe_dump(metadata))
    assert len(list(read_bag(root, cloud_topic=_CLOUD_TOPIC, image_topic=_IMAGE_TOPIC))) == 1
    struct.pack_into("<Q", data, 9, 2**40)
    (root / "data.bin").write_bytes(bytes(data))
    with pytest.raises(CloudFormatError, match=rf"data\.bin.*{2**40} bytes at offset 8, past the end"):
        read_bag(root, cloud_topic=_CLOUD_TOPIC)
