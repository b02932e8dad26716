"""NumPy (``.npy``, ``.npz``) and whitespace-separated text (``.xyz``, ``.txt``) clouds.

Columns are ``x y z`` or ``x y z r g b`` with integral colors 0-255; an ``.npz`` archive holds
key ``points`` and optionally ``colors``. A text file that starts with a PCD header is read as PCD.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import CloudFormatError
from affordgrasp.io.pcd import PCD_KEYS, parse_pcd
from affordgrasp.io.raw import FIRST_CONTENT_LINE, RawCloud, as_colors_rgb

__all__ = ["read_npy", "read_npz", "read_text"]


def read_npy(path: Path) -> RawCloud:
    """Read an (n, 3) or (n, 6) ``.npy`` array, in its own units."""
    array = np.load(path, allow_pickle=False)
    if not isinstance(array, np.ndarray):
        raise CloudFormatError(f"{path}: malformed: expected a single array, got an archive")
    return _from_columns(array, path)


def read_npz(path: Path) -> RawCloud:
    """Read the ``points`` and optional ``colors`` of an ``.npz`` archive; other keys are ignored."""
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
            colors = as_colors_rgb(color_values, path, "'colors'")
    return RawCloud(points.astype(np.float64), colors, {}, len(points), 1)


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
    return RawCloud(array[:, :3].astype(np.float64), colors, {}, len(array), 1)


def _numeric(array: NDArray, path: Path, what: str) -> NDArray:
    if array.dtype.kind not in "iuf":
        raise CloudFormatError(f"{path}: malformed: expected numeric {what}, got dtype {array.dtype}")
    return array
