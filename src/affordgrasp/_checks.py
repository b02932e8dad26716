"""Argument checks shared across the library, so each is worded the same everywhere."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp.errors import DegenerateCloudError, InputError

__all__ = ["MAX_EXTENT_M", "MIN_THICKNESS_RATIO", "as_points", "check_cloud", "check_count", "require_points"]

# The size range of one household object, metres: what unit detection and the fitter accept.
MAX_EXTENT_M = 3.0
# A cloud whose second or third principal extent is at most this fraction of the largest is
# collinear or coplanar.
MIN_THICKNESS_RATIO = 1e-3


def check_count(value: Any, name: str, *, allow_none: bool = False) -> None:
    """Raise :class:`InputError` unless ``value`` is an integer >= 1 (or None, if allowed);
    ``bool`` is refused although it is an ``int``."""
    if allow_none and value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(f"expected {name} as an integer >= 1{' or None' if allow_none else ''}, got {value!r}")


def check_cloud(
    points_m: ArrayLike,
    *,
    min_points: int,
    min_thickness_ratio: float = MIN_THICKNESS_RATIO,
) -> NDArray[np.float64]:
    """Validate a cloud that must span a volume; return it as an (n, 3) float64 array.

    Parameters
    ----------
    points_m
        (n, 3) float, metres.
    min_points
        Fewest points accepted.
    min_thickness_ratio
        The cloud is collinear or coplanar when its second or third principal extent (range of
        the points along the axes of the centred cloud's singular vectors) is at most this
        fraction of the largest.

    Raises
    ------
    InputError
        Not a numeric (n, 3) array, or non-finite coordinates.
    DegenerateCloudError
        Fewer than ``min_points`` points, or the points coincide, lie on a line or in a plane.
    """
    points = as_points(points_m, min_points=min_points)
    bad = int(np.count_nonzero(~np.all(np.isfinite(points), axis=1)))
    if bad:
        raise InputError(f"expected finite coordinates, got {bad} of {len(points)} points with NaN or inf")
    require_points(len(points), min_points)
    centred = points - points.mean(axis=0)
    _, _, axes = np.linalg.svd(centred, full_matrices=False)
    spans = np.ptp(centred @ axes.T, axis=0)
    largest = spans.max()
    if largest == 0:
        raise DegenerateCloudError(f"points coincide: all {len(points)} at one location")
    if spans[1] <= min_thickness_ratio * largest:
        raise DegenerateCloudError(
            f"points are collinear: second extent {spans[1] * 1e3:.1f} mm across {largest:.3g} m"
        )
    if spans[2] <= min_thickness_ratio * largest:
        raise DegenerateCloudError(
            f"points are coplanar: smallest extent {spans[2] * 1e3:.1f} mm across {largest:.3g} m"
        )
    return points


def as_points(points: ArrayLike, *, min_points: int) -> NDArray[np.float64]:
    """``points`` as an (n, 3) float64 array; :class:`DegenerateCloudError` when empty."""
    try:
        array = np.asarray(points)
    except (ValueError, TypeError) as exc:
        raise InputError(f"expected points as an (n, 3) array, got {type(points).__name__}: {exc}") from None
    if array.size == 0 and (array.ndim == 1 or array.shape[-1] == 3):
        raise DegenerateCloudError(f"expected at least {min_points} points, got 0 (empty cloud)")
    if array.dtype.kind not in "iuf":
        raise InputError(f"expected numeric points, got dtype {array.dtype}")
    if array.ndim != 2 or array.shape[1] != 3:
        raise InputError(f"expected points as an (n, 3) array, got shape {array.shape}")
    return array.astype(np.float64)


def require_points(count: int, min_points: int, after: str = "") -> None:
    """Raise :class:`DegenerateCloudError` when fewer than ``min_points`` remain (``after`` names the step)."""
    if count < min_points:
        prefix = f"after {after}: " if after else ""
        raise DegenerateCloudError(f"{prefix}expected at least {min_points} points, got {count}")
