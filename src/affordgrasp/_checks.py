"""Argument checks shared across the library, so each is worded the same everywhere."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp.errors import DegenerateCloudError, InputError

__all__ = [
    "MAX_EXTENT_M",
    "MIN_THICKNESS_RATIO",
    "as_points",
    "as_unit_vector",
    "as_vector",
    "check_cloud",
    "check_count",
    "check_rng",
    "require_points",
]

# The size range of one household object, metres: what unit detection and the fitter accept.
MAX_EXTENT_M = 3.0
# A cloud whose second or third principal extent is at most this fraction of the largest is
# collinear or coplanar.
MIN_THICKNESS_RATIO = 1e-3
# Below this norm the squares of a vector's entries are subnormal or zero and their sum has lost
# precision, so a vector that short is rescaled before it is normalised.
_MIN_EXACT_NORM = 1e-150


def check_count(value: Any, name: str, *, allow_none: bool = False) -> None:
    """Raise :class:`InputError` unless ``value`` is an integer >= 1 (or None, if allowed);
    ``bool`` is refused although it is an ``int``."""
    if allow_none and value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(f"expected {name} as an integer >= 1{' or None' if allow_none else ''}, got {value!r}")


def check_rng(rng: Any, name: str = "rng") -> None:
    """Raise :class:`InputError` unless ``rng`` is a ``numpy.random.Generator`` (the legacy
    ``RandomState`` draws other numbers from the same calls, so it is refused)."""
    if not isinstance(rng, np.random.Generator):
        raise InputError(f"expected {name} as a numpy.random.Generator, got {type(rng).__name__}")


def as_vector(value: ArrayLike, name: str, *, size: int = 3, ravel: bool = False) -> NDArray[np.float64]:
    """``value`` as a new (size,) float64 array of finite numbers.

    Parameters
    ----------
    value
        ``size`` numbers; with ``ravel`` any shape holding exactly ``size`` numbers, e.g. a
        (1, 3) row for a 3-vector, is flattened.
    name
        How the message names the argument.
    size
        Number of entries.

    Raises
    ------
    InputError
        Not numbers, not ``size`` of them, or NaN or inf among them.
    """
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"expected {name} as {size} finite numbers, got {value!r}") from None
    if ravel:
        array = array.reshape(-1)
    if array.shape != (size,):
        raise InputError(f"expected {name} as {size} finite numbers, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InputError(f"expected {name} as {size} finite numbers, got {array.tolist()}")
    return array


def as_unit_vector(value: ArrayLike, name: str, *, size: int = 3) -> NDArray[np.float64]:
    """``value`` divided by its Euclidean norm: a new (size,) float64 unit vector, same direction.

    Vectors so long or so short that the sum of their squares overflows or underflows are
    rescaled by their largest entry first, so every non-zero finite vector has a direction.

    Raises
    ------
    InputError
        Not ``size`` finite numbers (as :func:`as_vector`), or the zero vector.
    """
    vector = as_vector(value, name, size=size)
    with np.errstate(over="ignore"):  # an overflow is caught below
        norm = np.linalg.norm(vector)
    if not _MIN_EXACT_NORM < norm < np.inf:
        largest = np.max(np.abs(vector))
        if largest == 0.0:
            raise InputError(f"expected {name} as a non-zero vector, got {vector.tolist()}")
        vector = vector / largest
        norm = np.linalg.norm(vector)
    return vector / norm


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


def as_points(
    points: ArrayLike, *, min_points: int, name: str = "points", finite: bool = False
) -> NDArray[np.float64]:
    """``points`` as a new (n, 3) float64 array.

    Parameters
    ----------
    points
        (n, 3) numbers (integer or float dtype).
    min_points
        Fewest points the caller accepts. Only an empty cloud is refused here, with
        :class:`DegenerateCloudError`; counting the rest is :func:`require_points`'s. With 0, an
        empty array of any shape is no points and comes back as (0, 3).
    name
        How the messages name the argument.
    finite
        Refuse NaN and inf coordinates.

    Raises
    ------
    InputError
        Not a numeric (n, 3) array, or (with ``finite``) NaN or inf in it.
    DegenerateCloudError
        Empty, while ``min_points`` >= 1.
    """
    try:
        array = np.asarray(points)
    except (ValueError, TypeError) as exc:
        raise InputError(f"expected {name} as an (n, 3) array, got {type(points).__name__}: {exc}") from None
    if array.size == 0 and min_points == 0:
        return np.empty((0, 3))
    if array.size == 0 and (array.ndim == 1 or array.shape[-1] == 3):
        raise DegenerateCloudError(f"expected at least {min_points} points, got 0 (empty cloud)")
    if array.dtype.kind not in "iuf":
        raise InputError(f"expected numeric {name}, got dtype {array.dtype}")
    if array.ndim != 2 or array.shape[1] != 3:
        raise InputError(f"expected {name} as an (n, 3) array, got shape {array.shape}")
    if finite:
        bad = int(np.count_nonzero(~np.all(np.isfinite(array), axis=1)))
        if bad:
            raise InputError(f"expected {name} to be finite, got {bad} of {len(array)} points with NaN or inf")
    return array.astype(np.float64)


def require_points(count: int, min_points: int, after: str = "") -> None:
    """Raise :class:`DegenerateCloudError` when fewer than ``min_points`` remain (``after`` names the step)."""
    if count < min_points:
        prefix = f"after {after}: " if after else ""
        raise DegenerateCloudError(f"{prefix}expected at least {min_points} points, got {count}")
