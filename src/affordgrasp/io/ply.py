"""Stanford PLY files, ascii or binary, read and written by plyfile.

Of a file, the ``vertex`` element counts: ``x y z``, colors from ``red green blue`` (integers
0-255), every other vertex property as a field.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.typing import NDArray
from plyfile import PlyData, PlyElement, PlyParseError

from affordgrasp.errors import CloudFormatError
from affordgrasp.io.raw import XYZ, RawCloud, as_colors_rgb

__all__ = ["read_ply", "ply_writer"]

_PLY_COLORS = ("red", "green", "blue")


def read_ply(path: Path) -> RawCloud:
    """Read a ``.ply`` file's vertices, in its own units."""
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
    absent = [axis for axis in XYZ if axis not in names]
    if absent:
        raise CloudFormatError(
            f"{path}: malformed: expected vertex properties x, y, z, got {', '.join(names) or 'none'}"
        )
    data = vertex.data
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
