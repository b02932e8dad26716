"""PCD files (PCL's Point Cloud Data v0.7): ``ascii``, ``binary`` and ``binary_compressed``.

The header is parsed and checked here, and binary payloads are decoded by pypcd4. ASCII rows are
read with numpy, which accepts any run of blanks between columns (pypcd4 wants exactly one
space). ``rgb`` / ``rgba`` are unpacked to colors (PCL packing ``0xAARRGGBB``); in ASCII files a
color token is read as PCL writes it, the packed 32-bit integer in decimal, and a token that is
not such an integer is taken as the float32 bit pattern, as some other writers store it.

Sizes are checked before anything is allocated: the values per point (COUNT) against
:data:`MAX_VALUES_PER_POINT`, binary data against POINTS times the record size, a compressed
block against what LZF can expand to. Data must end where the header says (no trailing bytes,
no data for POINTS 0), and an ASCII file's last row must end in a newline (else it was cut).
"""

from __future__ import annotations

import io
import struct
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.typing import NDArray
from pypcd4 import Encoding, MetaData, PointCloud

from affordgrasp.errors import CloudFormatError
from affordgrasp.io.raw import FIRST_CONTENT_LINE, XYZ, RawCloud, check_not_text

__all__ = ["MAX_VALUES_PER_POINT", "PCD_KEYS", "read_pcd", "parse_pcd", "pcd_writer"]

PCD_KEYS = frozenset(
    {"VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA"}
)
"""The keys a PCD header line may start with."""
_PCD_REQUIRED = ("FIELDS", "SIZE", "TYPE", "WIDTH", "POINTS", "DATA")
_PCD_COLOR_FIELDS = ("rgb", "rgba")
# pypcd4 renames padding fields ("_") to a random name with this prefix.
_PCD_PADDING_PREFIX = "#$%&~~"
_UINT32_LIMIT = 2.0**32
MAX_VALUES_PER_POINT = 65536
"""Most values (the sum of COUNT over the fields) a PCD point may have; the widest descriptors PCL
writes (ESF 640, SHOT colour 1344) are far below it, and a damaged COUNT is refused before the
record layout is built."""
# One LZF back-reference of 3 bytes expands to at most 264 bytes.
_LZF_MAX_EXPANSION = 88


def read_pcd(path: Path) -> RawCloud:
    """Read a ``.pcd`` file, in its own units."""
    return parse_pcd(path.read_bytes(), path)


def parse_pcd(raw: bytes, path: Path) -> RawCloud:
    """Decode the bytes of a PCD file (``path`` names it in errors); every field is kept."""
    lines, data_offset = _split_pcd_header(raw, path)
    metadata, header = _pcd_metadata(lines, path)
    body = raw[data_offset:]
    ascii_data = metadata.data == Encoding.ASCII
    if ascii_data:
        table = _read_pcd_ascii(body, metadata, path)
    else:
        _check_pcd_binary_size(body, metadata, path)
        if metadata.data == Encoding.BINARY:
            check_not_text(body, path, "binary")
        # pypcd4 decodes the payload behind its own rendering of the (validated) header.
        normalised = metadata.compose_header().encode("ascii") + body
        try:
            table = PointCloud.from_fileobj(io.BytesIO(normalised)).pc_data
        except (RuntimeError, TypeError, ValueError) as exc:  # pypcd4 and lzf on a corrupt LZF block
            raise CloudFormatError(f"{path}: malformed: corrupt compressed block ({exc})") from exc

    with np.errstate(invalid="ignore"):  # a signalling NaN is still a NaN
        points = np.column_stack([table[axis] for axis in XYZ]).astype(np.float64)
    colors = None
    fields: dict[str, NDArray] = {}
    for name, count in zip(metadata.fields, metadata.count):
        if name in XYZ or name.startswith(_PCD_PADDING_PREFIX):
            continue
        if count == 1:
            values = np.array(table[name])
        else:
            values = np.column_stack([table[f"{name}__{i:04d}"] for i in range(count)])
        if name in _PCD_COLOR_FIELDS:
            values = _ascii_color_to_packed(values) if ascii_data else values
            if colors is None:
                colors = PointCloud.decode_rgb(np.ascontiguousarray(values))
                continue
        fields[name] = values
    viewpoint = np.array(metadata.viewpoint, dtype=np.float64) if "VIEWPOINT" in header else None
    return RawCloud(points, colors, fields, metadata.width, metadata.height, viewpoint)


def _split_pcd_header(raw: bytes, path: Path) -> tuple[list[str], int]:
    """Header lines up to and including DATA (comments dropped), and where the payload starts."""
    lines: list[str] = []
    offset = 0
    while (end := raw.find(b"\n", offset)) >= 0:
        try:
            line = raw[offset:end].decode("ascii").strip()
        except UnicodeDecodeError:
            raise CloudFormatError(f"{path}: bad header: non-text bytes before the DATA line") from None
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key = line.split()[0].upper()
        if key not in PCD_KEYS:
            raise CloudFormatError(f"{path}: bad header: expected a PCD header key, got {line[:60]!r}")
        lines.append(line)
        if key == "DATA":
            return lines, offset
    raise CloudFormatError(f"{path}: bad header: no DATA line")


def _pcd_metadata(lines: list[str], path: Path) -> tuple[MetaData, dict[str, list[str]]]:
    header = {line.split()[0].upper(): line.split()[1:] for line in lines}
    missing = [key for key in _PCD_REQUIRED if key not in header]
    if missing:
        raise CloudFormatError(f"{path}: bad header: missing {', '.join(missing)}")
    n_fields = len(header["FIELDS"])
    if "COUNT" not in header:  # optional in PCD v0.7, meaning one value per field
        lines = [*lines[:-1], "COUNT " + " ".join(["1"] * n_fields), lines[-1]]
        header["COUNT"] = ["1"] * n_fields
    for key in ("SIZE", "TYPE", "COUNT"):
        if len(header[key]) != n_fields:
            raise CloudFormatError(
                f"{path}: bad header: expected {n_fields} {key} entries (one per field), "
                f"got {len(header[key])}"
            )
    _check_counts(header["COUNT"], path)
    if "VIEWPOINT" in header and len(header["VIEWPOINT"]) != 7:
        raise CloudFormatError(
            f"{path}: bad header: expected 7 VIEWPOINT values, got {len(header['VIEWPOINT'])}"
        )
    try:
        metadata = MetaData.parse_header(lines)
        metadata.build_dtype()
    except (ValueError, KeyError) as exc:
        raise CloudFormatError(f"{path}: bad header: {_describe(exc)}") from exc
    absent = [axis for axis in XYZ if axis not in metadata.fields]
    if absent:
        raise CloudFormatError(f"{path}: bad header: no field {', '.join(absent)} among {metadata.fields}")
    if metadata.width * metadata.height != metadata.points:
        raise CloudFormatError(
            f"{path}: bad header: WIDTH x HEIGHT = {metadata.width} x {metadata.height} "
            f"but POINTS {metadata.points}"
        )
    for name, size, count in zip(metadata.fields, metadata.size, metadata.count):
        if name in XYZ + _PCD_COLOR_FIELDS and (count != 1 or (name in _PCD_COLOR_FIELDS and size != 4)):
            raise CloudFormatError(
                f"{path}: bad header: expected field {name!r} as one "
                f"{'4-byte ' if name in _PCD_COLOR_FIELDS else ''}value, got SIZE {size} COUNT {count}"
            )
    return metadata, header


def _check_counts(counts: list[str], path: Path) -> None:
    """COUNT entries are positive integers, at most MAX_VALUES_PER_POINT in all (checked before
    the record layout, which has one named column per value, is built)."""
    if not all(token.isdigit() and int(token) >= 1 for token in counts):
        raise CloudFormatError(f"{path}: bad header: expected COUNT entries as positive integers, "
                               f"got {' '.join(counts)[:80]!r}")
    total = sum(int(token) for token in counts)
    if total > MAX_VALUES_PER_POINT:
        raise CloudFormatError(f"{path}: bad header: expected at most {MAX_VALUES_PER_POINT} values per "
                               f"point (the sum of COUNT), got {total}")


def _describe(exc: Exception) -> str:
    """One line for a header error; pypcd4's (pydantic) validation errors list each bad entry."""
    if callable(errors := getattr(exc, "errors", None)):
        return "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in errors())
    return str(exc) or type(exc).__name__


def _read_pcd_ascii(body: bytes, metadata: MetaData, path: Path) -> NDArray:
    dtype = metadata.build_dtype()
    # Color tokens are decimal integers up to 2**32 in PCL's ASCII files: parse them exactly.
    read_dtype = np.dtype(
        [(name, np.float64 if name in _PCD_COLOR_FIELDS else dtype[name]) for name in dtype.names]
    )
    if FIRST_CONTENT_LINE.search(body) is None:
        table = np.empty(0, read_dtype)
    else:
        _check_last_row_complete(body, path)
        try:
            table = np.loadtxt(io.BytesIO(body), dtype=read_dtype, comments="#", ndmin=1)
        except ValueError as exc:
            raise CloudFormatError(
                f"{path}: malformed data (rows counted from the first data line): {exc}"
            ) from exc
    _check_count(metadata.points, len(table), path)
    return table


def _check_last_row_complete(body: bytes, path: Path) -> None:
    """Every ASCII row ends in a newline (PCL writes one after each), so a last data row without
    one is a file cut mid-row, perhaps mid-number, whose row count may still look right."""
    last = body.rstrip(b" \t").rsplit(b"\n", 1)[-1]
    if last.strip() and not last.lstrip().startswith(b"#"):
        raise CloudFormatError(
            f"{path}: truncated: the last data row {last.decode('ascii', 'replace')[-40:]!r} does not end "
            "in a newline (the file looks cut mid-row)"
        )


def _ascii_color_to_packed(values: NDArray[np.float64]) -> NDArray[np.uint32]:
    """Decimal color tokens -> packed uint32: integers as they are, anything else as float32 bits."""
    integral = (values == np.floor(values)) & (values >= 0) & (values < _UINT32_LIMIT)
    with np.errstate(over="ignore"):
        bits = values.astype(np.float32).view(np.uint32)
    return np.where(integral, np.where(integral, values, 0).astype(np.uint32), bits)


def _check_pcd_binary_size(body: bytes, metadata: MetaData, path: Path) -> None:
    itemsize = metadata.build_dtype().itemsize
    if metadata.data == Encoding.BINARY:
        _check_count(metadata.points, len(body) // itemsize, path)
        if len(body) != metadata.points * itemsize:
            raise CloudFormatError(
                f"{path}: expected {metadata.points * itemsize} bytes of point data, got {len(body)}"
            )
        return
    if metadata.points == 0:
        if body:
            raise CloudFormatError(f"{path}: malformed: header declares 0 points, "
                                   f"file holds {len(body)} bytes of data")
        return
    if len(body) < 8:
        raise CloudFormatError(f"{path}: truncated: no compressed block after the header")
    compressed_size, uncompressed_size = struct.unpack("<II", body[:8])
    if uncompressed_size != metadata.points * itemsize:
        raise CloudFormatError(
            f"{path}: malformed: header declares {metadata.points} points "
            f"({metadata.points * itemsize} bytes), compressed block holds {uncompressed_size} bytes"
        )
    if len(body) - 8 < compressed_size:
        raise CloudFormatError(
            f"{path}: truncated: compressed block declares {compressed_size} bytes, "
            f"file holds {len(body) - 8}"
        )
    if len(body) - 8 > compressed_size:
        raise CloudFormatError(
            f"{path}: malformed: {len(body) - 8 - compressed_size} bytes after the compressed block "
            f"of {compressed_size} bytes"
        )
    if uncompressed_size > _LZF_MAX_EXPANSION * compressed_size + 8:
        raise CloudFormatError(
            f"{path}: malformed: a compressed block of {compressed_size} bytes cannot hold "
            f"{uncompressed_size} bytes (LZF expands at most {_LZF_MAX_EXPANSION}-fold)"
        )


def _check_count(declared: int, held: int, path: Path) -> None:
    if held < declared:
        raise CloudFormatError(f"{path}: truncated: header declares {declared} points, file holds {held}")
    if held > declared:
        raise CloudFormatError(f"{path}: malformed: header declares {declared} points, file holds {held}")


def pcd_writer(
    points: NDArray[np.float32], colors: NDArray[np.uint8] | None, encoding: str
) -> Callable[[BinaryIO], None]:
    """A writer of (n, 3) float32 ``points`` and optional (n, 3) uint8 ``colors`` as a PCD
    stream in ``encoding``; colors are stored PCL-packed in an ``rgb`` field."""
    columns = [points[:, 0], points[:, 1], points[:, 2]]
    fields = list(XYZ)
    if colors is not None:
        columns.append(PointCloud.encode_rgb(colors))
        fields.append("rgb")
    cloud = PointCloud.from_points(columns, fields, [np.float32] * len(fields))

    def write(stream: BinaryIO) -> None:
        if encoding != "ascii":
            cloud.save(stream, encoding=Encoding(encoding))
            return
        # As in PCL's ASCII files: colors as packed integers; nine significant digits restore
        # any float32 exactly.
        stream.write(cloud.metadata.compose_header(data=Encoding.ASCII).encode("ascii"))
        table = np.column_stack([points.astype(np.float64)] + ([] if colors is None else
                                [columns[3].view(np.uint32).astype(np.float64)]))
        np.savetxt(stream, table, fmt=["%.9g"] * 3 + ([] if colors is None else ["%d"]))

    return write
