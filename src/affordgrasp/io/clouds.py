"""Point-cloud files in and out: PCD, PLY, NumPy and plain-text XYZ.

Formats read by :func:`read_cloud` (chosen by file extension, case-insensitive):

``.pcd``
    PCL's Point Cloud Data v0.7, ``ascii``, ``binary`` or ``binary_compressed``. The header is
    parsed and binary payloads are decoded by pypcd4. ASCII rows are read with numpy, which
    accepts any run of blanks between columns (pypcd4 wants exactly one space). Every field is
    kept; ``rgb`` / ``rgba`` are unpacked to colors (PCL packing ``0xAARRGGBB``). In ASCII files
    a color token is read as PCL writes it, the packed 32-bit integer in decimal; a token that
    is not such an integer is taken as the float32 bit pattern, as some other writers store it.
    ``VIEWPOINT`` (``tx ty tz qw qx qy qz``, the sensor pose in the cloud frame) becomes
    :attr:`Cloud.sensor2cloud`.
``.ply``
    Stanford PLY, ascii or binary, read by plyfile: the ``vertex`` element's ``x y z``, colors
    from ``red green blue`` (integers 0-255), every other vertex property as a field.
``.npy``
    An ``(n, 3)`` array ``x y z`` or ``(n, 6)`` array ``x y z r g b`` (colors integral, 0-255).
``.npz``
    Key ``points`` ``(n, 3)`` and optional key ``colors`` ``(n, 3)``; other keys are ignored.
``.xyz`` / ``.txt``
    Whitespace-separated columns ``x y z [r g b]``, ``#`` starts a comment. A ``.txt`` file that
    starts with a PCD header (as in the Cornell grasping data set) is read as PCD.

Formats with an explicit point count (PCD, PLY, NumPy) may hold zero points; a text file
without a single point row is an error, as that is how a damaged export usually looks.

Coordinates are scaled from the file's unit to metres; other fields (normals, intensities,
indices) are returned as stored. Every problem with a file raises
:class:`~affordgrasp.errors.CloudFormatError` naming the path.
"""

from __future__ import annotations

import io
import logging
import os
import re
import struct
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import BinaryIO

import numpy as np
from numpy.typing import ArrayLike, NDArray
from plyfile import PlyData, PlyElement, PlyParseError
from pypcd4 import Encoding, MetaData, PointCloud
from scipy.spatial.transform import Rotation

from affordgrasp.errors import CloudFormatError, InputError
from affordgrasp.io.files import atomic_write

__all__ = [
    "Cloud",
    "UNIT_TO_METRES",
    "read_cloud",
    "write_cloud",
    "READ_EXTENSIONS",
    "WRITE_ENCODINGS",
]

logger = logging.getLogger(__name__)

UNIT_TO_METRES: Mapping[str, float] = MappingProxyType({"m": 1.0, "cm": 0.01, "mm": 0.001})
"""Multiplier that turns a coordinate in the named unit into metres."""

WRITE_ENCODINGS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {".pcd": ("binary", "ascii", "binary_compressed"), ".ply": ("binary", "ascii")}
)
"""Encodings :func:`write_cloud` accepts per extension (PLY ``binary`` is little-endian)."""

_PCD_KEYS = frozenset(
    {"VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA"}
)
_PCD_REQUIRED = ("FIELDS", "SIZE", "TYPE", "WIDTH", "POINTS", "DATA")
_PCD_COLOR_FIELDS = ("rgb", "rgba")
# pypcd4 renames padding fields ("_") to a random name with this prefix.
_PCD_PADDING_PREFIX = "#$%&~~"
_XYZ = ("x", "y", "z")
_PLY_COLORS = ("red", "green", "blue")
_UINT32_LIMIT = 2.0**32
# First line of a text file that is neither blank nor a comment.
_FIRST_CONTENT_LINE = re.compile(rb"^[ \t]*([^#\s][^\r\n]*)", re.MULTILINE)
# Errors third-party readers raise on damaged input; turned into CloudFormatError.
_LIBRARY_ERRORS = (OSError, ValueError, TypeError, KeyError, IndexError, EOFError, struct.error,
                   zipfile.BadZipFile, PlyParseError)


@dataclass(frozen=True, eq=False)
class Cloud:
    """A point cloud as read from a file.

    Attributes
    ----------
    points_m
        (n, 3) float64, metres, the file's frame and point order. Non-finite points are kept
        (organised clouds mark missing depth with NaN).
    colors_rgb
        (n, 3) uint8, 0-255, or None when the file has no colors.
    fields
        Every other per-point field by name (e.g. ``'index'``, ``'intensity'``, ``'normal_x'``),
        as stored: (n,) arrays, or (n, count) for multi-valued PCD fields. Read-only.
    width, height
        Organised layout: ``points_m[row * width + col]``; ``height`` is 1 if unorganised.
    sensor2cloud
        (4, 4) float64 homogeneous transform sensor -> cloud frame (translation in metres), from
        the PCD ``VIEWPOINT`` header when the file has one, else None.
    """

    points_m: NDArray[np.float64]
    colors_rgb: NDArray[np.uint8] | None
    fields: Mapping[str, NDArray]
    width: int
    height: int
    sensor2cloud: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        try:
            points = np.array(self.points_m, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError("expected points as an (n, 3) array of numbers, got ragged or non-numeric data") from None
        if points.ndim != 2 or points.shape[1] != 3:
            raise InputError(f"expected points as an (n, 3) array, got shape {points.shape}")
        n = len(points)
        if self.width * self.height != n:
            raise InputError(f"expected width * height == {n} points, got {self.width} x {self.height}")
        colors = None
        if self.colors_rgb is not None:
            colors = np.array(self.colors_rgb)
            if colors.shape != (n, 3) or colors.dtype != np.uint8:
                raise InputError(
                    f"expected colors as an ({n}, 3) uint8 array, got shape {colors.shape} {colors.dtype}"
                )
            colors.setflags(write=False)
        fields = {}
        for name, values in self.fields.items():
            values = np.array(values)
            if values.ndim == 0 or len(values) != n:
                raise InputError(f"expected field {name!r} with {n} values, got {len(values)}")
            values.setflags(write=False)
            fields[name] = values
        pose = None
        if self.sensor2cloud is not None:
            pose = np.array(self.sensor2cloud, dtype=np.float64)
            if pose.shape != (4, 4):
                raise InputError(f"expected sensor2cloud as a (4, 4) transform, got shape {pose.shape}")
            pose.setflags(write=False)
        points.setflags(write=False)
        object.__setattr__(self, "points_m", points)
        object.__setattr__(self, "colors_rgb", colors)
        object.__setattr__(self, "fields", MappingProxyType(fields))
        object.__setattr__(self, "sensor2cloud", pose)

    def __len__(self) -> int:
        return len(self.points_m)


@dataclass(frozen=True)
class _Raw:
    """What a format reader returns, in file units."""

    points: NDArray[np.float64]
    colors: NDArray[np.uint8] | None
    fields: dict[str, NDArray]
    width: int
    height: int
    viewpoint: NDArray[np.float64] | None = None  # tx ty tz qw qx qy qz


# --------------------------------------------------------------------------- reading


def read_cloud(path: str | os.PathLike[str], *, units: str = "m") -> Cloud:
    """Read a point cloud file (PCD, PLY, NPY, NPZ, XYZ/TXT; see the module docstring).

    Parameters
    ----------
    path
        The file; its extension selects the format.
    units
        The unit the file's coordinates are in: ``"m"``, ``"cm"`` or ``"mm"``. Coordinates and
        the viewpoint translation are converted to metres.

    Raises
    ------
    InputError
        ``units`` is not one of the above.
    CloudFormatError
        The file is missing, has an unknown extension, or is truncated or malformed.
    """
    scale = _unit_scale(units)
    path = Path(path)
    reader = _READERS.get(path.suffix.lower())
    if reader is None:
        raise CloudFormatError(
            f"{path}: unknown extension {path.suffix!r}; expected one of {', '.join(READ_EXTENSIONS)}"
        )
    if not path.is_file():
        raise CloudFormatError(f"{path}: no such file")
    try:
        raw = reader(path)
    except CloudFormatError:
        raise
    except OSError as exc:
        raise CloudFormatError(f"{path}: cannot read: {exc}") from exc
    except _LIBRARY_ERRORS as exc:
        raise CloudFormatError(f"{path}: malformed: {exc}") from exc
    sensor2cloud = None
    if raw.viewpoint is not None:
        sensor2cloud = _viewpoint_to_pose(raw.viewpoint, scale, path)
    logger.debug("read %d points from %s (units %s)", len(raw.points), path, units)
    return Cloud(
        points_m=raw.points * scale,
        colors_rgb=raw.colors,
        fields=raw.fields,
        width=raw.width,
        height=raw.height,
        sensor2cloud=sensor2cloud,
    )


def _unit_scale(units: str) -> float:
    if units not in UNIT_TO_METRES:
        raise InputError(f"expected units in {sorted(UNIT_TO_METRES)}, got {units!r}")
    return UNIT_TO_METRES[units]


def _viewpoint_to_pose(viewpoint: NDArray[np.float64], scale: float, path: Path) -> NDArray[np.float64]:
    translation, quat_wxyz = viewpoint[:3], viewpoint[3:]
    if not np.all(np.isfinite(viewpoint)) or not np.any(quat_wxyz):
        raise CloudFormatError(
            f"{path}: bad header: expected VIEWPOINT with a finite, non-zero quaternion, "
            f"got {viewpoint.tolist()}"
        )
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat(np.roll(quat_wxyz, -1)).as_matrix()  # scipy wants x y z w
    pose[:3, 3] = translation * scale
    return pose


def _read_pcd(path: Path) -> _Raw:
    return _parse_pcd(path.read_bytes(), path)


def _parse_pcd(raw: bytes, path: Path) -> _Raw:
    lines, data_offset = _split_pcd_header(raw, path)
    metadata, header = _pcd_metadata(lines, path)
    body = raw[data_offset:]
    ascii_data = metadata.data == Encoding.ASCII
    if ascii_data:
        table = _read_pcd_ascii(body, metadata, path)
    else:
        _check_pcd_binary_size(body, metadata, path)
        # pypcd4 decodes the payload behind its own rendering of the (validated) header.
        normalised = metadata.compose_header().encode("ascii") + body
        table = PointCloud.from_fileobj(io.BytesIO(normalised)).pc_data

    points = np.column_stack([table[axis] for axis in _XYZ]).astype(np.float64)
    colors = None
    fields: dict[str, NDArray] = {}
    for name, count in zip(metadata.fields, metadata.count):
        if name in _XYZ or name.startswith(_PCD_PADDING_PREFIX):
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
    return _Raw(points, colors, fields, metadata.width, metadata.height, viewpoint)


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
        if key not in _PCD_KEYS:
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
    if "VIEWPOINT" in header and len(header["VIEWPOINT"]) != 7:
        raise CloudFormatError(
            f"{path}: bad header: expected 7 VIEWPOINT values, got {len(header['VIEWPOINT'])}"
        )
    try:
        metadata = MetaData.parse_header(lines)
        metadata.build_dtype()
    except (ValueError, KeyError) as exc:
        raise CloudFormatError(f"{path}: bad header: {_describe(exc)}") from exc
    absent = [axis for axis in _XYZ if axis not in metadata.fields]
    if absent:
        raise CloudFormatError(f"{path}: bad header: no field {', '.join(absent)} among {metadata.fields}")
    if metadata.width * metadata.height != metadata.points:
        raise CloudFormatError(
            f"{path}: bad header: WIDTH x HEIGHT = {metadata.width} x {metadata.height} "
            f"but POINTS {metadata.points}"
        )
    for name, size, count in zip(metadata.fields, metadata.size, metadata.count):
        if name in _XYZ + _PCD_COLOR_FIELDS and (count != 1 or (name in _PCD_COLOR_FIELDS and size != 4)):
            raise CloudFormatError(
                f"{path}: bad header: expected field {name!r} as one "
                f"{'4-byte ' if name in _PCD_COLOR_FIELDS else ''}value, got SIZE {size} COUNT {count}"
            )
    return metadata, header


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
    if _FIRST_CONTENT_LINE.search(body) is None:
        table = np.empty(0, read_dtype)
    else:
        try:
            table = np.loadtxt(io.BytesIO(body), dtype=read_dtype, comments="#", ndmin=1)
        except ValueError as exc:
            raise CloudFormatError(
                f"{path}: malformed data (rows counted from the first data line): {exc}"
            ) from exc
    _check_count(metadata.points, len(table), path)
    return table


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


def _check_count(declared: int, held: int, path: Path) -> None:
    if held < declared:
        raise CloudFormatError(f"{path}: truncated: header declares {declared} points, file holds {held}")
    if held > declared:
        raise CloudFormatError(f"{path}: malformed: header declares {declared} points, file holds {held}")


def _read_ply(path: Path) -> _Raw:
    try:
        ply = PlyData.read(str(path))
    except PlyParseError as exc:
        row = getattr(exc, "row", None)
        element = getattr(exc, "element", None)
        if getattr(exc, "message", "") == "early end-of-file" and element is not None and row is not None:
            raise CloudFormatError(
                f"{path}: truncated: header declares {element.count} {element.name} entries, "
                f"file holds {row}"
            ) from exc
        raise CloudFormatError(f"{path}: malformed: {exc}") from exc
    if "vertex" not in ply:
        raise CloudFormatError(f"{path}: malformed: expected a 'vertex' element, got {[e.name for e in ply]}")
    vertex = ply["vertex"]
    names = [prop.name for prop in vertex.properties]
    absent = [axis for axis in _XYZ if axis not in names]
    if absent:
        raise CloudFormatError(
            f"{path}: malformed: expected vertex properties x, y, z, got {', '.join(names) or 'none'}"
        )
    data = vertex.data
    points = np.column_stack([data[axis] for axis in _XYZ]).astype(np.float64)
    colors = None
    if all(name in names for name in _PLY_COLORS):
        colors = _as_colors(np.column_stack([data[name] for name in _PLY_COLORS]), path, "red/green/blue")
    skip = set(_XYZ) | (set(_PLY_COLORS) if colors is not None else set())
    fields = {name: np.array(data[name]) for name in names if name not in skip}
    return _Raw(points, colors, fields, len(points), 1)


def _read_npy(path: Path) -> _Raw:
    array = np.load(path, allow_pickle=False)
    if not isinstance(array, np.ndarray):
        raise CloudFormatError(f"{path}: malformed: expected a single array, got an archive")
    return _from_columns(array, path)


def _read_npz(path: Path) -> _Raw:
    with np.load(path, allow_pickle=False) as archive:
        if "points" not in archive.files:
            raise CloudFormatError(f"{path}: malformed: expected key 'points', got {archive.files}")
        points = _numeric(archive["points"], path, "points")
        if points.ndim != 2 or points.shape[1] != 3:
            raise CloudFormatError(
                f"{path}: malformed: expected 'points' of shape (n, 3), got {points.shape}"
            )
        colors = None
        if "colors" in archive.files:
            color_values = _numeric(archive["colors"], path, "colors")
            if color_values.shape != points.shape:
                raise CloudFormatError(
                    f"{path}: malformed: expected 'colors' of shape {points.shape}, got {color_values.shape}"
                )
            colors = _as_colors(color_values, path, "'colors'")
    return _Raw(points.astype(np.float64), colors, {}, len(points), 1)


def _read_text(path: Path) -> _Raw:
    raw = path.read_bytes()
    first = _FIRST_CONTENT_LINE.search(raw)
    if first is None:
        raise CloudFormatError(f"{path}: malformed: no point rows")
    if first.group(1).split()[0].decode("ascii", errors="replace").upper() in _PCD_KEYS:
        return _parse_pcd(raw, path)
    try:
        table = np.loadtxt(io.BytesIO(raw), dtype=np.float64, comments="#", ndmin=2)
    except ValueError as exc:
        raise CloudFormatError(f"{path}: malformed: {exc}") from exc
    return _from_columns(table, path)


def _from_columns(array: NDArray, path: Path) -> _Raw:
    array = _numeric(array, path, "array")
    if array.ndim != 2 or array.shape[1] not in (3, 6):
        raise CloudFormatError(
            f"{path}: malformed: expected 3 columns (x y z) or 6 (x y z r g b), got shape {array.shape}"
        )
    colors = _as_colors(array[:, 3:], path, "columns r g b") if array.shape[1] == 6 else None
    return _Raw(array[:, :3].astype(np.float64), colors, {}, len(array), 1)


def _numeric(array: NDArray, path: Path, what: str) -> NDArray:
    if array.dtype.kind not in "iuf":
        raise CloudFormatError(f"{path}: malformed: expected numeric {what}, got dtype {array.dtype}")
    return array


def _as_colors(values: NDArray, path: Path, what: str) -> NDArray[np.uint8]:
    if values.dtype == np.uint8:
        return values
    valid = (values == np.round(values)) & (values >= 0) & (values <= 255)
    if not np.all(valid):
        bad = values[~valid].ravel()[0]
        raise CloudFormatError(f"{path}: malformed: expected {what} as integers 0-255, got {bad}")
    return values.astype(np.uint8)


_READERS: dict[str, Callable[[Path], _Raw]] = {
    ".pcd": _read_pcd,
    ".ply": _read_ply,
    ".npy": _read_npy,
    ".npz": _read_npz,
    ".xyz": _read_text,
    ".txt": _read_text,
}
READ_EXTENSIONS: tuple[str, ...] = tuple(_READERS)
"""File extensions :func:`read_cloud` understands."""


# --------------------------------------------------------------------------- writing


def write_cloud(
    path: str | os.PathLike[str],
    points_m: ArrayLike,
    *,
    colors_rgb: ArrayLike | None = None,
    encoding: str = "binary",
) -> Path:
    """Write a point cloud as PCD or PLY, atomically.

    Coordinates are stored as float32 metres, colors as PCL-packed ``rgb`` (PCD) or
    ``red green blue`` bytes (PLY). The file is written to a temporary file in the same directory
    and moved into place, so a failed write leaves any previous file untouched and no partial file.

    Parameters
    ----------
    path
        Target file, ``.pcd`` or ``.ply``.
    points_m
        (n, 3) float, metres; non-finite values are written as they are.
    colors_rgb
        Optional (n, 3) uint8 colors.
    encoding
        PCD: ``"binary"``, ``"ascii"`` or ``"binary_compressed"`` (written as ``binary`` when
        LZF cannot shrink the data, as pypcd4 does). PLY: ``"binary"`` (binary_little_endian)
        or ``"ascii"``.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        Bad points, colors or encoding.
    CloudFormatError
        Unknown extension, or the file cannot be written.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in WRITE_ENCODINGS:
        raise CloudFormatError(
            f"{path}: unknown extension {path.suffix!r} for writing; "
            f"expected one of {', '.join(WRITE_ENCODINGS)}"
        )
    if encoding not in WRITE_ENCODINGS[suffix]:
        raise InputError(
            f"expected encoding in {list(WRITE_ENCODINGS[suffix])} for {suffix}, got {encoding!r}"
        )
    points = np.asarray(points_m)
    if points.ndim != 2 or points.shape[1] != 3 or points.dtype.kind not in "iuf":
        raise InputError(
            f"expected points as a numeric (n, 3) array, got shape {points.shape} {points.dtype}"
        )
    points = points.astype(np.float32)
    colors = None
    if colors_rgb is not None:
        colors = np.asarray(colors_rgb)
        if colors.shape != points.shape or colors.dtype != np.uint8:
            raise InputError(
                f"expected colors as an ({len(points)}, 3) uint8 array, "
                f"got shape {colors.shape} {colors.dtype}"
            )
    writer = _pcd_writer if suffix == ".pcd" else _ply_writer
    try:
        atomic_write(path, writer(points, colors, encoding))
    except _LIBRARY_ERRORS as exc:
        raise CloudFormatError(f"{path}: cannot write: {exc}") from exc
    logger.debug("wrote %d points to %s (%s)", len(points), path, encoding)
    return path


def _pcd_writer(
    points: NDArray[np.float32], colors: NDArray[np.uint8] | None, encoding: str
) -> Callable[[BinaryIO], None]:
    columns = [points[:, 0], points[:, 1], points[:, 2]]
    fields = list(_XYZ)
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


def _ply_writer(
    points: NDArray[np.float32], colors: NDArray[np.uint8] | None, encoding: str
) -> Callable[[BinaryIO], None]:
    dtype = [(axis, "<f4") for axis in _XYZ] + ([] if colors is None else [(c, "u1") for c in _PLY_COLORS])
    vertex = np.empty(len(points), dtype=dtype)
    for i, axis in enumerate(_XYZ):
        vertex[axis] = points[:, i]
    if colors is not None:
        for i, name in enumerate(_PLY_COLORS):
            vertex[name] = colors[:, i]
    ply = PlyData([PlyElement.describe(vertex, "vertex")], text=encoding == "ascii", byte_order="<")
    return ply.write
