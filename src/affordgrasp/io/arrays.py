"""NumPy (``.npy``, ``.npz``) and whitespace-separated text (``.xyz``, ``.txt``) clouds.

Columns are ``x y z`` or ``x y z r g b`` with integral colors 0-255; an ``.npz`` archive holds
key ``points`` and optionally ``colors``. A text file that starts with a PCD header is read as PCD.

A ``.npy`` header's shape is checked against the bytes the file (or the archive member) holds
before any array is allocated, and an archive member's declared size against its compressed size
(deflate expands at most about 1032-fold), so a damaged header cannot ask for terabytes.
"""

from __future__ import annotations

import io
import lzma
import math
import struct
import tokenize
import zipfile
import zlib
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import CloudFormatError
from affordgrasp.io.pcd import PCD_KEYS, parse_pcd
from affordgrasp.io.raw import FIRST_CONTENT_LINE, RawCloud, as_colors_rgb

__all__ = ["read_npy", "read_npz", "read_text"]


# What numpy's header parser and zipfile's decompressors raise on damaged bytes.
_DECODE_ERRORS = (ValueError, SyntaxError, tokenize.TokenError, TypeError, RecursionError, KeyError,
                  OverflowError, EOFError, struct.error, zipfile.BadZipFile, zlib.error, lzma.LZMAError,
                  NotImplementedError, RuntimeError, OSError)
_DEFLATE_MAX_EXPANSION = 1032
_NPY_HEADER_READERS = {(1, 0): np.lib.format.read_array_header_1_0,
                       (2, 0): np.lib.format.read_array_header_2_0}


def read_npy(path: Path) -> RawCloud:
    """Read an (n, 3) or (n, 6) ``.npy`` array, in its own units."""
    with open(path, "rb") as stream:
        size = stream.seek(0, io.SEEK_END)
        stream.seek(0)
        if stream.read(4) == b"PK\x03\x04":
            raise CloudFormatError(f"{path}: malformed: expected a single array, got an archive")
        stream.seek(0)
        array = _decode_npy(stream, size, path, "array")
    return _from_columns(array, path)


def read_npz(path: Path) -> RawCloud:
    """Read the ``points`` and optional ``colors`` of an ``.npz`` archive; other keys are ignored."""
    try:
        with zipfile.ZipFile(path) as archive:
            members = {name.removesuffix(".npy"): name for name in reversed(archive.namelist())}
            if "points" not in members:
                raise CloudFormatError(f"{path}: malformed: expected key 'points', got {sorted(members)}")
            points = _numeric(_member(archive, members["points"], path), path, "points")
            if points.ndim != 2 or points.shape[1] != 3:
                raise CloudFormatError(
                    f"{path}: malformed: expected 'points' of shape (n, 3), got {points.shape}"
                )
            colors = None
            if "colors" in members:
                color_values = _numeric(_member(archive, members["colors"], path), path, "colors")
                if color_values.shape != points.shape:
                    raise CloudFormatError(
                        f"{path}: malformed: expected 'colors' of shape {points.shape}, got {color_values.shape}"
                    )
                colors = as_colors_rgb(color_values, path, "'colors'")
    except CloudFormatError:
        raise
    except _DECODE_ERRORS as exc:
        raise CloudFormatError(f"{path}: malformed archive: {exc}") from exc
    return RawCloud(_as_float64(points), colors, {}, len(points), 1)


def _member(archive: zipfile.ZipFile, name: str, path: Path) -> NDArray:
    info = archive.getinfo(name)
    if info.compress_size > path.stat().st_size:
        raise CloudFormatError(f"{path}: malformed: member {name!r} declares {info.compress_size} compressed "
                               f"bytes, more than the archive's {path.stat().st_size}")
    if info.file_size > _DEFLATE_MAX_EXPANSION * info.compress_size + 1024:
        raise CloudFormatError(f"{path}: malformed: member {name!r} declares {info.file_size} bytes "
                               f"from {info.compress_size} compressed bytes")
    with archive.open(info) as stream:
        array = _decode_npy(stream, info.file_size, path, f"member {name!r}")
        if stream.read(1):
            raise CloudFormatError(f"{path}: malformed: member {name!r} holds bytes after its array")
    return array


def _decode_npy(stream: BinaryIO, size: int, path: Path, what: str) -> NDArray:
    """The array of a ``.npy`` stream of ``size`` bytes; its shape is checked against ``size``
    before the data is read."""
    try:
        version = np.lib.format.read_magic(stream)
        reader = _NPY_HEADER_READERS.get(version)
        if reader is None:
            raise CloudFormatError(f"{path}: malformed: {what}: expected .npy format version 1.0 or 2.0, "
                                   f"got {version[0]}.{version[1]}")
        shape, fortran_order, dtype = reader(stream)
    except CloudFormatError:
        raise
    except _DECODE_ERRORS as exc:
        raise CloudFormatError(f"{path}: malformed: {what}: bad .npy header ({exc})") from exc
    if dtype.hasobject:
        raise CloudFormatError(f"{path}: malformed: expected numeric {what}, got dtype {dtype} (Python objects)")
    if any(extent < 0 for extent in shape):
        raise CloudFormatError(f"{path}: malformed: {what}: negative extent in shape {shape}")
    data_bytes = math.prod(shape) * dtype.itemsize
    held = size - stream.tell()
    if data_bytes != held:
        state = "truncated" if data_bytes > held else "malformed"
        raise CloudFormatError(f"{path}: {state}: {what}: header shape {shape} of {dtype} needs "
                               f"{data_bytes} bytes, file holds {held}")
    buffer = stream.read(data_bytes)
    if len(buffer) != data_bytes:
        raise CloudFormatError(f"{path}: truncated: {what}: expected {data_bytes} bytes of data, got {len(buffer)}")
    return np.frombuffer(buffer, dtype=dtype).reshape(shape, order="F" if fortran_order else "C")


def read_text(path: Path) -> RawCloud:
    """Read ``x y z [r g b]`` rows (``#`` starts a comment), or PCD if the file starts with its header."""
    raw = path.read_bytes()
    first = FIRST_CONTENT_LINE.search(raw)
    if first is None:
        raise CloudFormatError(f"{path}: malformed: no point rows")
    if first.group(1).split()[0].decode("ascii", errors="replace").upper() in PCD_KEYS:
        return parse_pcd(raw, path)
    try:
        table = np.loadtxt(io.BytesIO(raw), dtype=np.float64, comments="#", ndmin=2)
    except ValueError as exc:
        raise CloudFormatError(f"{path}: malformed: {exc}") from exc
    return _from_columns(table, path)


def _from_columns(array: NDArray, path: Path) -> RawCloud:
    array = _numeric(array, path, "array")
    if array.ndim != 2 or array.shape[1] not in (3, 6):
        raise CloudFormatError(
            f"{path}: malformed: expected 3 columns (x y z) or 6 (x y z r g b), got shape {array.shape}"
        )
    colors = as_colors_rgb(array[:, 3:], path, "columns r g b") if array.shape[1] == 6 else None
    return RawCloud(_as_float64(array[:, :3]), colors, {}, len(array), 1)


def _as_float64(array: NDArray) -> NDArray[np.float64]:
    with np.errstate(invalid="ignore"):  # a signalling NaN is still a NaN
        return array.astype(np.float64, copy=False)


def _numeric(array: NDArray, path: Path, what: str) -> NDArray:
    if array.dtype.kind not in "iuf":
        raise CloudFormatError(f"{path}: malformed: expected numeric {what}, got dtype {array.dtype}")
    return array
