"""A cheap structural check of a ROS 1 bag (format 2.0) before it is handed to rosbags.

rosbags reads each record length from the file and asks for that many bytes at once, so one
damaged 32-bit length makes Python reserve up to 4 GiB. This scan walks the top-level records
with small reads and seeks only, and refuses a bag whose lengths or positions point outside it.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import BinaryIO

from affordgrasp.errors import CloudFormatError

__all__ = ["check_bag1"]

MAGIC = b"#ROSBAG V2.0\n"
# Record ops of the ROS 1 bag format 2.0.
_OP_INDEX_DATA, _OP_BAG_HEADER, _OP_CHUNK, _OP_CHUNK_INFO = 0x04, 0x03, 0x05, 0x06
# Header fields longer than this are never needed here (message definitions, topic names), so
# they are skipped by seeking, which bounds the buffer the scan reads into.
_MAX_FIELD_BYTES = 256
# rosbags reads an index data record as a fixed 55-byte block: a 47-byte header then data_len.
_INDEX_DATA_HEADER_BYTES = 47
_U32 = struct.Struct("<I")


def _read_u32(src: BinaryIO) -> int | None:
    raw = src.read(4)
    return None if len(raw) != 4 else _U32.unpack(raw)[0]


def _header_fields(src: BinaryIO, start: int, length: int) -> dict[bytes, bytes]:
    """The short fields of the header of ``length`` bytes at ``start`` (already known to fit)."""
    fields: dict[bytes, bytes] = {}
    end = start + length
    pos = start
    src.seek(pos)
    while pos + 4 <= end:
        size = _read_u32(src)
        pos += 4
        if size is None or pos + size > end:
            raise _Damaged(f"header field of {size} bytes at offset {pos - 4} overruns its header (ends at {end})")
        if size <= _MAX_FIELD_BYTES:
            name, sep, value = src.read(size).partition(b"=")
            if sep:
                fields[name] = value
        else:
            src.seek(size, os.SEEK_CUR)
        pos += size
    if pos != end:
        raise _Damaged(f"header ending at offset {end} has {end - pos} stray bytes")
    return fields


class _Damaged(Exception):
    """A length or position outside the bag (internal, becomes a CloudFormatError)."""


def _uint(fields: dict[bytes, bytes], name: bytes, size: int) -> int | None:
    value = fields.get(name)
    return None if value is None or len(value) != size else int.from_bytes(value, "little")


def check_bag1(path: Path) -> None:
    """Refuse a ROS 1 bag whose record lengths or index positions exceed the file.

    Every top-level record (``header_len`` uint32, header, ``data_len`` uint32, data) must fit in
    the bytes left; the bag header's ``index_pos``, each chunk info's ``chunk_pos`` must be the
    offset of a record of the right kind, each chunk info's data must hold its ``count`` entries,
    and each chunk must be followed by its index data records. A file not starting with the
    format 2.0 line is left to rosbags to refuse.

    Raises
    ------
    CloudFormatError
        Naming the file and the offset of the damage.
    """
    size = None
    try:
        with path.open("rb") as src:
            size = os.fstat(src.fileno()).st_size
            if src.read(len(MAGIC)) != MAGIC:
                return
            _scan(src, size)
    except _Damaged as exc:
        raise CloudFormatError(f"{path}: expected a ROS 1 bag whose records fit in its {size} bytes, "
                               f"got {exc}") from None
    except OSError as exc:
        raise CloudFormatError(f"{path}: expected a readable ROS 1 bag, got {type(exc).__name__}: {exc}") from None


def _scan(src: BinaryIO, size: int) -> None:
    records: dict[int, tuple[int | None, int, int]] = {}  # offset: (op, header_len, data_len)
    order: list[int] = []
    index_pos: int | None = None
    chunk_infos: list[tuple[int, int | None]] = []  # (offset of the record, chunk_pos)
    pos = len(MAGIC)
    while pos < size:
        src.seek(pos)
        header_len = _read_u32(src)
        if header_len is None:
            raise _Damaged(f"a record length cut short at offset {pos}")
        if header_len > size - pos - 4:
            raise _Damaged(f"a record header of {header_len} bytes at offset {pos}, past the end")
        fields = _header_fields(src, pos + 4, header_len)
        data_at = pos + 4 + header_len
        src.seek(data_at)
        data_len = _read_u32(src)
        if data_len is None:
            raise _Damaged(f"a record data length cut short at offset {data_at}")
        if data_len > size - data_at - 4:
            raise _Damaged(f"record data of {data_len} bytes at offset {data_at}, past the end")
        op = _uint(fields, b"op", 1)
        if op == _OP_BAG_HEADER and index_pos is None:
            index_pos = _uint(fields, b"index_pos", 8)
        elif op == _OP_CHUNK_INFO:
            count = _uint(fields, b"count", 4)
            if count is not None and count * 8 != data_len:
                raise _Damaged(f"a chunk info record at offset {pos} listing {count} connections in "
                               f"{data_len} bytes (expected {count * 8})")
            chunk_infos.append((pos, _uint(fields, b"chunk_pos", 8)))
        records[pos] = (op, header_len, data_len)
        order.append(pos)
        pos = data_at + 4 + data_len
    if index_pos is not None and index_pos != size and index_pos not in records:
        raise _Damaged(f"index_pos {index_pos} in the bag header, not the offset of a record")
    following = {offset: k for k, offset in enumerate(order)}
    for info_at, chunk_pos in chunk_infos:
        if chunk_pos is None:
            continue  # rosbags refuses the missing or malformed field itself
        if chunk_pos not in records or records[chunk_pos][0] != _OP_CHUNK:
            raise _Damaged(f"chunk_pos {chunk_pos} in the chunk info at offset {info_at}, not the offset of a chunk")
        connections = records[info_at][2] // 8
        after = order[following[chunk_pos] + 1:following[chunk_pos] + 1 + connections]
        for offset in after:
            op, header_len, _ = records[offset]
            if op != _OP_INDEX_DATA or header_len != _INDEX_DATA_HEADER_BYTES:
                raise _Damaged(f"a record at offset {offset} where the index data of the chunk at "
                               f"offset {chunk_pos} belongs")
        if len(after) < connections:
            raise _Damaged(f"the chunk at offset {chunk_pos} followed by {len(after)} index data records, "
                           f"expected {connections}")


MCAP_MAGIC = b"\x89MCAP0\r\n"
_MCAP_CHUNK, _MCAP_CHUNK_INDEX, _MCAP_FOOTER = 0x06, 0x08, 0x02
_U64 = struct.Struct("<Q")


def check_mcap(path: Path) -> None:
    """Refuse an MCAP file whose record lengths, summary offsets or chunk index sizes exceed it.

    Every top-level record (``op`` uint8, ``length`` uint64, body) must fit before the closing
    magic; the footer's summary offsets must be 0 or the offset of a record; each chunk index
    must point at a chunk record that holds the compressed size it states. A file without the
    MCAP magic at both ends is left to rosbags to refuse.

    Raises
    ------
    CloudFormatError
        Naming the file and the offset of the damage.
    """
    size = None
    try:
        with path.open("rb") as src:
            size = os.fstat(src.fileno()).st_size
            if size < 2 * len(MCAP_MAGIC) + 9 or src.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                return
            src.seek(size - len(MCAP_MAGIC))
            if src.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                return
            _scan_mcap(src, size)
    except _Damaged as exc:
        raise CloudFormatError(f"{path}: expected an MCAP file whose records fit in its {size} bytes, "
                               f"got {exc}") from None
    except OSError as exc:
        raise CloudFormatError(f"{path}: expected a readable MCAP file, got {type(exc).__name__}: {exc}") from None


def _scan_mcap(src: BinaryIO, size: int) -> None:
    end = size - len(MCAP_MAGIC)
    records: dict[int, tuple[int, int]] = {}  # offset: (op, body length)
    footer: bytes | None = None
    indexes: list[tuple[int, bytes]] = []
    pos = len(MCAP_MAGIC)
    while pos < end:
        src.seek(pos)
        head = src.read(9)
        if len(head) != 9:
            raise _Damaged(f"a record cut short at offset {pos}")
        op, length = head[0], _U64.unpack_from(head, 1)[0]
        if length > end - pos - 9:
            raise _Damaged(f"a record of {length} bytes at offset {pos}, past the end")
        records[pos] = (op, length)
        if op == _MCAP_FOOTER and length >= 16:
            footer = src.read(16)
        elif op == _MCAP_CHUNK_INDEX and length <= 1 << 16:
            indexes.append((pos, src.read(length)))
        pos += 9 + length
    for value in (() if footer is None else (_U64.unpack_from(footer, 0)[0], _U64.unpack_from(footer, 8)[0])):
        if value != 0 and value not in records:
            raise _Damaged(f"summary offset {value} in the footer, not the offset of a record")
    for at, body in indexes:
        try:
            chunk_at = _U64.unpack_from(body, 16)[0]
            (map_len,) = _U32.unpack_from(body, 32)
            cursor = 36 + map_len + 8
            (name_len,) = _U32.unpack_from(body, cursor)
            (compressed,) = _U64.unpack_from(body, cursor + 4 + name_len)
        except struct.error:
            continue  # rosbags refuses the malformed index itself
        chunk = records.get(chunk_at)
        if chunk is None or chunk[0] != _MCAP_CHUNK:
            raise _Damaged(f"chunk offset {chunk_at} in the chunk index at offset {at}, not the offset of a chunk")
        # rosbags reads the compressed records from after the chunk's fixed fields and name.
        if 40 + name_len + compressed > chunk[1]:
            raise _Damaged(f"a compressed size of {compressed} bytes in the chunk index at offset {at}, "
                           f"more than the chunk at offset {chunk_at} holds")
