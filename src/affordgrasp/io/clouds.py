"""Point-cloud files in and out: PCD, PLY, NumPy and plain-text XYZ.

Formats read by :func:`read_cloud` (chosen by file extension, case-insensitive):

``.pcd``
    PCL's Point Cloud Data v0.7, ``ascii``, ``binary`` or ``binary_compressed``. Any run of
    blanks may separate ASCII columns. Every field is kept; ``rgb`` / ``rgba`` are unpacked to
    colors (PCL packing ``0xAARRGGBB``). In ASCII files a color token is read as PCL writes it,
    the packed 32-bit integer in decimal; a token that is not such an integer is taken as the
    float32 bit pattern, as some other writers store it.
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
indices) are returned as stored. Non-finite coordinates (NaN, inf) are kept as they are; a finite
coordinate or viewpoint translation beyond :data:`MAX_COORDINATE_M` is refused, as no sensor
measures it and damaged or mislabelled binary data decodes to such values. A ``VIEWPOINT``
quaternion must have unit norm (within :data:`QUATERNION_NORM_TOLERANCE`). Every problem with a
file raises :class:`~affordgrasp.errors.CloudFormatError` naming the path; memory stays bounded
by the file's size (counts in a header are checked against it before anything is allocated).

Each format has its module (:mod:`~affordgrasp.io.pcd`, :mod:`~affordgrasp.io.ply`,
:mod:`~affordgrasp.io.arrays`); this one holds the :class:`Cloud` they are read into, picks the
reader or writer by extension and converts units.
"""

from __future__ import annotations

import logging
import os
import struct
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray
from plyfile import PlyParseError
from scipy.spatial.transform import Rotation

from affordgrasp.errors import CloudFormatError, InputError, OutputError
from affordgrasp.io.arrays import read_npy, read_npz, read_text
from affordgrasp.io.files import atomic_write
from affordgrasp.io.pcd import pcd_writer, read_pcd
from affordgrasp.io.ply import ply_writer, read_ply
from affordgrasp.io.raw import RawCloud

__all__ = [
    "Cloud",
    "MAX_COORDINATE_M",
    "QUATERNION_NORM_TOLERANCE",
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

MAX_COORDINATE_M = 1e6
"""Largest finite coordinate magnitude :func:`read_cloud` accepts, in metres (1000 km)."""

QUATERNION_NORM_TOLERANCE = 0.01
"""How far from 1 the norm of a PCD ``VIEWPOINT`` quaternion may be (it is then normalised)."""

# Errors third-party readers raise on damaged input; turned into CloudFormatError.
_LIBRARY_ERRORS = (OSError, ValueError, TypeError, KeyError, IndexError, EOFError, struct.error,
                   OverflowError, zipfile.BadZipFile, PlyParseError)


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
    points_m = raw.points if scale == 1.0 else raw.points * scale
    _check_magnitudes(points_m, path)
    logger.debug("read %d points from %s (units %s)", len(raw.points), path, units)
    return Cloud(
        points_m=points_m,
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


def _check_magnitudes(points_m: NDArray[np.float64], path: Path) -> None:
    # fmin / fmax skip NaN: one pass each, and no temporary array for the usual cloud.
    if points_m.size == 0 or (np.fmax.reduce(points_m, axis=None) <= MAX_COORDINATE_M
                              and np.fmin.reduce(points_m, axis=None) >= -MAX_COORDINATE_M):
        return
    with np.errstate(invalid="ignore"):
        absurd = (np.abs(points_m) > MAX_COORDINATE_M) & np.isfinite(points_m)
    if np.any(absurd):
        row = int(np.flatnonzero(absurd.any(axis=1))[0])
        raise CloudFormatError(
            f"{path}: malformed: expected coordinates within {MAX_COORDINATE_M:g} m, got "
            f"{points_m[row].tolist()} at point {row} (damaged data, or a wrong encoding or units?)"
        )


def _viewpoint_to_pose(viewpoint: NDArray[np.float64], scale: float, path: Path) -> NDArray[np.float64]:
    translation, quat_wxyz = viewpoint[:3], viewpoint[3:]
    if not np.all(np.isfinite(viewpoint)) or not np.any(quat_wxyz):
        raise CloudFormatError(
            f"{path}: bad header: expected VIEWPOINT with a finite, non-zero quaternion, "
            f"got {viewpoint.tolist()}"
        )
    with np.errstate(over="ignore"):
        norm = float(np.linalg.norm(quat_wxyz))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise CloudFormatError(
            f"{path}: bad header: expected the VIEWPOINT quaternion qw qx qy qz of unit norm, "
            f"got norm {norm:.6g} ({quat_wxyz.tolist()})"
        )
    translation_m = translation * scale
    if np.any(np.abs(translation_m) > MAX_COORDINATE_M):
        raise CloudFormatError(
            f"{path}: bad header: expected the VIEWPOINT translation within {MAX_COORDINATE_M:g} m, "
            f"got {translation_m.tolist()} m"
        )
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat(np.roll(quat_wxyz / norm, -1)).as_matrix()  # scipy wants x y z w
    pose[:3, 3] = translation_m
    return pose


_READERS: dict[str, Callable[[Path], RawCloud]] = {
    ".pcd": read_pcd,
    ".ply": read_ply,
    ".npy": read_npy,
    ".npz": read_npz,
    ".xyz": read_text,
    ".txt": read_text,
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
    writer = pcd_writer if suffix == ".pcd" else ply_writer
    try:
        atomic_write(path, writer(points, colors, encoding))
    except OutputError:
        raise
    except _LIBRARY_ERRORS as exc:
        raise CloudFormatError(f"{path}: cannot write: {exc}") from exc
    logger.debug("wrote %d points to %s (%s)", len(points), path, encoding)
    return path

