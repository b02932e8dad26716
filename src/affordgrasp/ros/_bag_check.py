"""A cheap structural check of a ROS 1 bag (format 2.0) or an MCAP file before rosbags reads it.

rosbags reads each record length from the file and asks for that many bytes at once, so one
damaged length makes Python reserve up to 4 GiB (ROS 1) or far more (MCAP); and it expands a
compressed chunk (bz2 or lz4 in ROS 1, zstd or lz4 in MCAP) in one call, however large the
result. This scan walks the top-level records with small reads and seeks only, refuses a file
whose lengths or positions point outside it, and expands each compressed chunk in pieces, with
its output bounded by the uncompressed size the chunk declares and by :data:`MAX_CHUNK_BYTES`,
refusing a chunk that expands to any other size. Memory stays bounded by the piece size whatever
the file holds; the price is one extra pass of decompression over a compressed bag per open.
"""

from __future__ import annotations

import bz2
import os
import re
import struct
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO, Protocol

from affordgrasp.errors import CloudFormatError

__all__ = ["MAGIC", "MAX_CHUNK_BYTES", "MCAP_MAGIC", "check_bag1", "check_mcap"]

MAX_CHUNK_BYTES = 256 << 20
"""Largest uncompressed size of a compressed chunk read, bytes (256 MiB).

Recorders close a chunk near 768 KiB (``rosbag record``) or 4 MiB (the MCAP writer of rosbag2),
and a single message larger than that (an 8K RGBA image is 133 MB) gets a chunk of its own, so
this only refuses sizes no recorder writes, while keeping what rosbags holds in memory for a
chunk (compressed plus expanded bytes) well under a gigabyte."""

MAGIC = b"#ROSBAG V2.0\n"
# The format line as rosbags matches it: on the line decoded as UTF-8, any one character between
# the two numbers, which must give version 2.0 (so "#ROSBAG V2W0" opens as a bag too).
_FORMAT_LINE = re.compile(r"#ROSBAG V(\d+).(\d+)\n")
MCAP_MAGIC = b"\x89MCAP0\r\n"
# Record ops of the ROS 1 bag format 2.0.
_OP_INDEX_DATA, _OP_BAG_HEADER, _OP_CHUNK, _OP_CHUNK_INFO = 0x04, 0x03, 0x05, 0x06
# Record ops of MCAP.
_MCAP_CHUNK, _MCAP_CHUNK_INDEX, _MCAP_FOOTER = 0x06, 0x08, 0x02
# Header fields longer than this are never needed here (message definitions, topic names), so
# they are skipped by seeking, which bounds the buffer the scan reads into.
_MAX_FIELD_BYTES = 256
# rosbags reads an index data record as a fixed 55-byte block: a 47-byte header then data_len.
_INDEX_DATA_HEADER_BYTES = 47
# Compressed bytes read per step when expanding a chunk (the memory the check holds).
_PIECE_BYTES = 1 << 20
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")


class _Damaged(Exception):
    """A length, position or compressed stream the file cannot hold (internal, becomes a CloudFormatError)."""


# --------------------------------------------------------------------------- shared


def _check(path: Path, kind: str, recognised: Callable[[BinaryIO, int], bool],
           scan: Callable[[BinaryIO, int], None]) -> None:
    """Run ``scan(src, size)`` on the file if ``recognised(src, size)``; damage is a CloudFormatError."""
    size = None
    try:
        with path.open("rb") as src:
            size = os.fstat(src.fileno()).st_size
            if recognised(src, size):
                scan(src, size)
    except _Damaged as exc:
        raise CloudFormatError(f"{path}: expected an intact {kind} (records within its {size} bytes, "
                               f"chunks expanding to their stated size), got {exc}") from None
    except OSError as exc:
        raise CloudFormatError(f"{path}: expected a readable {kind}, got {type(exc).__name__}: {exc}") from None


class _Decompressor(Protocol):
    eof: bool
    needs_input: bool
    unused_data: bytes | None

    def decompress(self, data: bytes, max_length: int = -1) -> bytes: ...


def _zstd():
    try:  # the zstd module rosbags itself uses: the standard library's from Python 3.14
        from compression import zstd
    except ImportError:
        from backports import zstd
    return zstd


def _zstd_decompressor() -> _Decompressor:
    return _zstd().ZstdDecompressor()


def _lz4_decompressor() -> _Decompressor:
    import lz4.frame

    return lz4.frame.LZ4FrameDecompressor()


def _decode_errors() -> tuple[type[Exception], ...]:
    """What the decompressors raise on a damaged stream: bz2 OSError or EOFError, lz4 RuntimeError."""
    return OSError, EOFError, RuntimeError, _zstd().ZstdError


# Compression name: (new decompressor, whether rosbags expands every concatenated stream or the
# first only). bz2.decompress and zstd.decompress take all, lz4.frame.decompress the first frame.
_DECOMPRESSORS: dict[str, tuple[Callable[[], _Decompressor], bool]] = {
    "bz2": (bz2.BZ2Decompressor, True), "zstd": (_zstd_decompressor, True), "lz4": (_lz4_decompressor, False),
}
# The compressions each format names (rosbags refuses any other itself).
_BAG1_COMPRESSIONS, _MCAP_COMPRESSIONS = frozenset({"bz2", "lz4"}), frozenset({"zstd", "lz4"})


def _check_expansion(src: BinaryIO, start: int, length: int, compression: str, declared: int | None,
                     where: int) -> None:
    """The ``length`` compressed bytes at ``start`` expand to exactly ``declared`` bytes.

    The output is counted, never kept, and decompression stops one byte past ``declared``.
    """
    if declared is None:
        raise _Damaged(f"a {compression} chunk at offset {where} without a readable uncompressed size")
    if declared > MAX_CHUNK_BYTES:
        raise _Damaged(f"a {compression} chunk at offset {where} stating {declared} uncompressed bytes, "
                       f"more than the {MAX_CHUNK_BYTES} read")
    new, every_stream = _DECOMPRESSORS[compression]
    errors = _decode_errors()
    decompressor = new()
    produced, left, carry, stalled = 0, length, b"", False
    src.seek(start)
    while True:
        if decompressor.eof:
            carry = decompressor.unused_data or b""
            if not every_stream or (not carry and not left):
                break
            decompressor = new()  # a further stream, expanded as rosbags expands it
        if carry:
            piece, carry = carry, b""
        elif decompressor.needs_input or stalled:
            piece = src.read(min(_PIECE_BYTES, left))
            if not piece:
                raise _Damaged(f"the {compression} data of the chunk at offset {where} cut short")
            left -= len(piece)
        else:
            piece = b""
        try:
            out = decompressor.decompress(piece, max_length=declared + 1 - produced)
        except errors as exc:
            raise _Damaged(f"{compression} data of the chunk at offset {where} that does not decompress "
                           f"({type(exc).__name__}: {exc})") from None
        stalled = not out and not piece  # no output without input: it wants more input
        produced += len(out)
        if produced > declared:
            raise _Damaged(f"a {compression} chunk at offset {where} expanding past the {declared} "
                           f"bytes it states")
    if produced != declared:
        raise _Damaged(f"a {compression} chunk at offset {where} expanding to {produced} bytes, "
                       f"it states {declared}")


def _read_u32(src: BinaryIO) -> int | None:
    raw = src.read(4)
    return None if len(raw) != 4 else _U32.unpack(raw)[0]


# --------------------------------------------------------------------------- ROS 1


def check_bag1(path: Path) -> None:
    """Refuse a ROS 1 bag whose record lengths or index positions exceed the file.

    Every top-level record (``header_len`` uint32, header, ``data_len`` uint32, data) must fit in
    the bytes left; the bag header's ``index_pos``, each chunk info's ``chunk_pos`` must be the
    offset of a record of the right kind, each chunk info's data must hold its ``count`` entries,
    and each chunk must be followed by its index data records. A bz2 or lz4 chunk must expand to
    the ``size`` its header states, at most :data:`MAX_CHUNK_BYTES`. A file not starting with the
    format 2.0 line is left to rosbags to refuse.

    Raises
    ------
    CloudFormatError
        Naming the file and the offset of the damage.
    """
    _check(path, "ROS 1 bag", _bag1_recognised, _scan_bag1)


def _bag1_recognised(src: BinaryIO, size: int) -> bool:
    """Whether rosbags reads the file as a bag of format 2.0 (``src`` left after the format line)."""
    line = src.readline(_MAX_FIELD_BYTES)
    if line.startswith(MAGIC[:9]) and not line.endswith(b"\n"):
        raise _Damaged(f"a format line without its end in the first {len(line)} bytes")
    try:
        match = _FORMAT_LINE.match(line.decode())
    except UnicodeDecodeError:
        return False  # rosbags refuses it itself
    return match is not None and int(match[1]) * 100 + int(match[2]) == 200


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


def _uint(fields: dict[bytes, bytes], name: bytes, size: int) -> int | None:
    value = fields.get(name)
    return None if value is None or len(value) != size else int.from_bytes(value, "little")


def _scan_bag1(src: BinaryIO, size: int) -> None:
    records: dict[int, tuple[int | None, int, int]] = {}  # offset: (op, header_len, data_len)
    order: list[int] = []
    index_pos: int | None = None
    chunk_infos: list[tuple[int, int | None]] = []  # (offset of the record, chunk_pos)
    compressed: list[tuple[int, int, int, str, int | None]] = []  # (record, data at, data_len, compression, size)
    pos = src.tell()  # after the format line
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
        elif op == _OP_CHUNK:
            compression = fields.get(b"compression", b"").decode("latin-1")
            if compression in _BAG1_COMPRESSIONS:
                compressed.append((pos, data_at + 4, data_len, compression, _uint(fields, b"size", 4)))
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
    # Last: expanding is the slow part, and the cheap checks above refuse most damage first.
    for at, data_at, data_len, compression, declared in compressed:
        _check_expansion(src, data_at, data_len, compression, declared, at)


# --------------------------------------------------------------------------- MCAP


def check_mcap(path: Path) -> None:
    """Refuse an MCAP file whose record lengths, summary offsets or chunk index sizes exceed it.

    Every top-level record (``op`` uint8, ``length`` uint64, body) must fit before the closing
    magic; the footer's summary offsets must be 0 or the offset of a record; each chunk's
    compression name and compressed records must fit in it, and a zstd or lz4 chunk must expand
    to the uncompressed size it states, at most :data:`MAX_CHUNK_BYTES`; each chunk index must
    point at a chunk record and state the same compression and sizes as that chunk. A file
    without the MCAP magic at both ends is left to rosbags to refuse.

    Raises
    ------
    CloudFormatError
        Naming the file and the offset of the damage.
    """
    _check(path, "MCAP file", _mcap_recognised, _scan_mcap)


def _mcap_recognised(src: BinaryIO, size: int) -> bool:
    """Whether the file opens with the MCAP magic; without the closing one too it is damaged.

    rosbags reads the header record before it looks for the closing magic, so a cut file with a
    damaged header length is refused here rather than left to it.
    """
    if src.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        return False
    src.seek(max(size - len(MCAP_MAGIC), 0))
    if size < 2 * len(MCAP_MAGIC) + 9 or src.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        raise _Damaged("an MCAP file without its closing magic: cut short")
    return True


# A chunk record's fixed fields: message start and end times, uncompressed size (uint64 each),
# uncompressed crc (uint32), then the compression name's length (uint32).
_CHUNK_FIXED = struct.Struct("<QQQII")


def _mcap_chunk(src: BinaryIO, at: int, length: int) -> tuple[str, int, int, int]:
    """(compression, uncompressed size, offset of the compressed records, compressed size) of a chunk."""
    if length < _CHUNK_FIXED.size + 8:
        raise _Damaged(f"a chunk record of {length} bytes at offset {at}, shorter than its fixed fields")
    *_, uncompressed, _, name_len = _CHUNK_FIXED.unpack(src.read(_CHUNK_FIXED.size))
    if _CHUNK_FIXED.size + name_len + 8 > length:
        raise _Damaged(f"a compression name of {name_len} bytes in the chunk at offset {at}, past its end")
    name = src.read(min(name_len, _MAX_FIELD_BYTES)).decode("latin-1")
    src.seek(at + 9 + _CHUNK_FIXED.size + name_len)
    (compressed,) = _U64.unpack(src.read(8))
    records_at = at + 9 + _CHUNK_FIXED.size + name_len + 8
    if compressed > at + 9 + length - records_at:
        raise _Damaged(f"{compressed} compressed bytes in the chunk at offset {at}, more than it holds")
    return name, uncompressed, records_at, compressed


def _scan_mcap(src: BinaryIO, size: int) -> None:
    end = size - len(MCAP_MAGIC)
    records: dict[int, tuple[int, int]] = {}  # offset: (op, body length)
    chunks: dict[int, tuple[str, int, int, int]] = {}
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
        elif op == _MCAP_CHUNK:
            chunks[pos] = _mcap_chunk(src, pos, length)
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
            name = body[cursor + 4:cursor + 4 + name_len].decode("latin-1")
            compressed, uncompressed = struct.unpack_from("<QQ", body, cursor + 4 + name_len)
        except struct.error:
            continue  # rosbags refuses the malformed index itself
        chunk = chunks.get(chunk_at)
        if chunk is None:
            raise _Damaged(f"chunk offset {chunk_at} in the chunk index at offset {at}, not the offset of a chunk")
        # rosbags reads the chunk through its index: the two must agree for the check to hold.
        if compressed != chunk[3]:
            raise _Damaged(f"a compressed size of {compressed} bytes in the chunk index at offset {at}, "
                           f"the chunk at offset {chunk_at} holds {chunk[3]}")
        if (name, uncompressed) != chunk[:2]:
            raise _Damaged(f"the chunk index at offset {at} stating {name!r} compression and {uncompressed} "
                           f"uncompressed bytes, the chunk at offset {chunk_at} {chunk[0]!r} and {chunk[1]}")
    for at, (name, uncompressed, records_at, compressed) in chunks.items():
        if name in _MCAP_COMPRESSIONS:
            _check_expansion(src, records_at, compressed, name, uncompressed, at)
