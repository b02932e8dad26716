"""Stanford PLY files, ascii or binary, read and written by plyfile.

Of a file, the ``vertex`` element counts: ``x y z``, colors from ``red green blue`` (integers
0-255), every other vertex property as a field.

The header's element counts are checked against the file's size before plyfile allocates
anything, and the data must end where the header says: a file holding more rows or bytes than
declared is refused, as one holding fewer is (the rows beyond the count would be dropped).
"""

from __future__ import annotations

import io
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.typing import NDArray
from plyfile import PlyData, PlyElement, PlyListProperty, PlyParseError

from affordgrasp.errors import CloudFormatError
from affordgrasp.io.raw import XYZ, RawCloud, as_colors_rgb, check_not_text

__all__ = ["read_ply", "ply_writer"]

_PLY_COLORS = ("red", "green", "blue")
_END_HEADER = re.compile(rb"[\r\n]end_header(?:\r\n|\n|\r|$)")
MAX_HEADER_BYTES = 1 << 20
"""Longest PLY header read (1 MiB): the header is parsed a character at a time."""


def read_ply(path: Path) -> RawCloud:
    """Read a ``.ply`` file's vertices, in its own units."""
    with open(path, "rb") as stream:
        size = os.fstat(stream.fileno()).st_size
        head = stream.read(MAX_HEADER_BYTES)
        header_end = _header_end(head, path)
        try:  # plyfile's header parser, alone: PlyData.read would go on to allocate the rows
            declared = PlyData._parse_header(io.BytesIO(head[:header_end]))
        except PlyParseError as exc:
            raise CloudFormatError(f"{path}: malformed: {exc}") from exc
        _check_counts(declared, size - header_end, path)
        stream.seek(0)
        if declared.text:
            # Rows are parsed one by one in either case; from memory, the rows can be counted after.
            whole = stream.read()
            ply = _read_body(io.BytesIO(whole), path)
            _check_text_rows(ply, whole[header_end:], path)
        else:
            check_not_text(head[header_end:], path, "binary")
            ply = _read_body(stream, path)  # a real file: plyfile maps vertex rows without a copy
            if (trailing := size - stream.tell()) > 0:
                raise CloudFormatError(
                    f"{path}: malformed: {trailing} bytes after the entries the header declares "
                    f"({_entries(ply)}; more entries than declared?)"
                )
    return _vertices(ply, path)


def _header_end(head: bytes, path: Path) -> int:
    """Offset of the first data byte (after ``end_header`` and its line end: LF, CRLF or CR)."""
    if not head.startswith(b"ply"):
        raise CloudFormatError(f"{path}: malformed: expected a PLY file starting with 'ply', got {head[:20]!r}")
    found = _END_HEADER.search(head)
    if found is None:
        raise CloudFormatError(f"{path}: malformed: no end_header line within the first {MAX_HEADER_BYTES} bytes")
    return found.end()


def _entries(ply: PlyData) -> str:
    return ", ".join(f"{element.count} {element.name}" for element in ply.elements) or "no elements"


def _check_counts(ply: PlyData, body_bytes: int, path: Path) -> None:
    """Refuse counts the file cannot hold, before plyfile allocates ``count`` rows of each element.

    A binary row takes at least its fixed-size properties plus each list's length field; an ASCII
    row at least one character and a separator per property (or its line end)."""
    needed = 0
    for element in ply.elements:
        if element.count < 0:
            raise CloudFormatError(f"{path}: malformed: expected a count >= 0 for element "
                                   f"{element.name!r}, got {element.count}")
        if ply.text:
            row_bytes = max(1, 2 * len(element.properties))
        else:
            row_bytes = sum(np.dtype(p.list_dtype()[0] if isinstance(p, PlyListProperty) else p.dtype()).itemsize
                            for p in element.properties)
        room = max(0, body_bytes - needed)
        needed += element.count * row_bytes
        if needed > body_bytes:
            held = room // row_bytes if row_bytes else 0
            raise CloudFormatError(
                f"{path}: truncated: header declares {element.count} {element.name} entries, file holds "
                f"{'at most ' if ply.text or _has_lists(element) else ''}{held} ({body_bytes} bytes of data)"
            )


def _has_lists(element: PlyElement) -> bool:
    return any(isinstance(p, PlyListProperty) for p in element.properties)


def _check_text_rows(ply: PlyData, body: bytes, path: Path) -> None:
    """An ASCII file holds one line per row: exactly as many rows as declared, the last one ended."""
    declared = sum(element.count for element in ply.elements)
    lines = body.split(b"\n")
    extra = [line for line in lines[declared:] if line.strip()]
    if extra:
        raise CloudFormatError(
            f"{path}: malformed: {len(extra)} more rows than the header declares ({_entries(ply)})"
        )
    if declared and len(lines) == declared and lines[-1].strip():
        raise CloudFormatError(
            f"{path}: truncated: the last row {lines[-1].decode('ascii', 'replace')[-40:]!r} does not "
            "end in a newline (the file looks cut mid-row)"
        )


def _read_body(stream: BinaryIO, path: Path) -> PlyData:
    try:
        # An ASCII value beyond its property's type (1e300 for a float) is an error, not an inf.
        with np.errstate(over="raise", invalid="raise"):
            return PlyData.read(stream)
    except FloatingPointError as exc:
        raise CloudFormatError(f"{path}: malformed: a value beyond the range of its property's type ({exc})") from exc
    except PlyParseError as exc:
        row = getattr(exc, "row", None)
        element = getattr(exc, "element", None)
        if getattr(exc, "message", "") == "early end-of-file" and element is not None and row is not None:
            raise CloudFormatError(
                f"{path}: truncated: header declares {element.count} {element.name} entries, "
                f"file holds {row}"
            ) from exc
        raise CloudFormatError(f"{path}: malformed: {exc}") from exc
    except (OverflowError, ValueError) as exc:  # plyfile: a list length beyond its type, a bad number
        raise CloudFormatError(f"{path}: malformed: {exc}") from exc


def _vertices(ply: PlyData, path: Path) -> RawCloud:
    if "vertex" not in ply:
        raise CloudFormatError(f"{path}: malformed: expected a 'vertex' element, got {[e.name for e in ply]}")
    vertex = ply["vertex"]
    names = [prop.name for prop in vertex.properties]
    absent = [axis for axis in XYZ if axis not in names]
    if absent:
        raise CloudFormatError(
            f"{path}: malformed: expected vertex properties x, y, z, got {', '.join(names) or 'none'}"
        )
    data = vertex.data
    with np.errstate(invalid="ignore"):  # a signalling NaN is still a NaN
        points = np.column_stack([data[axis] for axis in XYZ]).astype(np.float64)
    colors = None
    if all(name in names for name in _PLY_COLORS):
        colors = as_colors_rgb(np.column_stack([data[name] for name in _PLY_COLORS]), path, "red/green/blue")
    skip = set(XYZ) | (set(_PLY_COLORS) if colors is not None else set())
    fields = {name: np.array(data[name]) for name in names if name not in skip}
    return RawCloud(points, colors, fields, len(points), 1)


def ply_writer(
    points: NDArray[np.float32], colors: NDArray[np.uint8] | None, encoding: str
) -> Callable[[BinaryIO], None]:
    """A writer of (n, 3) float32 ``points`` and optional (n, 3) uint8 ``colors`` as a PLY
    stream, ``"ascii"`` or ``"binary"`` (little-endian)."""
    dtype = [(axis, "<f4") for axis in XYZ] + ([] if colors is None else [(c, "u1") for c in _PLY_COLORS])
    vertex = np.empty(len(points), dtype=dtype)
    for i, axis in enumerate(XYZ):
        vertex[axis] = points[:, i]
    if colors is not None:
        for i, name in enumerate(_PLY_COLORS):
            vertex[name] = colors[:, i]
    ply = PlyData([PlyElement.describe(vertex, "vertex")], text=encoding == "ascii", byte_order="<")
    return ply.write
