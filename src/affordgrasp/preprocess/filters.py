"""Outlier removal and voxel downsampling.

Statistical outlier removal drops a point whose mean distance to its ``outlier_neighbours``
nearest neighbours exceeds the cloud's mean of that distance by more than ``outlier_std_ratio``
standard deviations. Voxel downsampling finds the smallest voxel size (by bisection on a log
scale) whose occupied voxels fit a point budget and keeps one centroid per voxel, colors
averaged.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from affordgrasp.preprocess.options import PreprocessOptions

__all__ = ["inliers_by_neighbour_distance", "voxel_downsample"]

# Linear voxel keys are ix + nx * (iy + ny * iz); this many cells per axis keeps them in int64.
_MAX_CELLS_PER_AXIS = 2**20


def inliers_by_neighbour_distance(
    points: NDArray[np.float64], options: PreprocessOptions
) -> tuple[NDArray[np.bool_], str]:
    """(n,) bool, which of the (n, 3) ``points`` are not outliers, and the step's detail line."""
    k = min(options.outlier_neighbours, len(points) - 1)
    if k < 1:
        return np.ones(len(points), dtype=bool), "skipped: a single point"
    distances, _ = cKDTree(points).query(points, k=k + 1)
    score = distances[:, 1:].mean(axis=1)  # column 0 is the point itself
    threshold = score.mean() + options.outlier_std_ratio * score.std()
    keep = score <= threshold
    return keep, (
        f"removed {np.count_nonzero(~keep)} with mean distance to {k} neighbours > {threshold * 1e3:.3g} mm"
    )


def voxel_downsample(
    points: NDArray[np.float64], colors: NDArray[np.uint8] | None, max_points: int, rtol: float
) -> tuple[NDArray[np.float64], NDArray[np.uint8] | None, float]:
    """At most ``max_points`` voxel centroids of the (n, 3) metre ``points``, their averaged
    (n, 3) uint8 colors (None without colors), and the voxel size in metres (0 when every
    point coincides). The size is the smallest within a relative ``rtol`` that fits the budget."""
    origin = points.min(axis=0)
    extent = float(np.max(points.max(axis=0) - origin))
    if extent == 0:  # every point lands in one voxel, whatever its size
        centroids, averaged = _voxel_centroids(points, colors, np.zeros(len(points), dtype=np.int64))
        return centroids, averaged, 0.0

    def keys(size: float) -> NDArray[np.int64]:
        cells = np.floor((points - origin) / size).astype(np.int64)
        dims = cells.max(axis=0) + 1
        return cells[:, 0] + dims[0] * (cells[:, 1] + dims[1] * cells[:, 2])

    def occupied(size: float) -> int:
        return len(np.unique(keys(size)))

    # Bracket the size by doubling or halving from a first guess (a surface `extent` wide holds
    # about max_points voxels at that size), then bisect on a log scale. Invariant: `high` fits
    # the budget and `low` does not, unless even the finest grid fits.
    finest = extent / min(len(points), _MAX_CELLS_PER_AXIS)
    high = low = max(finest, extent / np.sqrt(max_points))
    if occupied(high) <= max_points:
        while low > finest and occupied(low := max(finest, low / 2)) <= max_points:
            high = low
    else:
        while occupied(high := 2 * high) > max_points:
            low = high
    while high > low * (1.0 + rtol):
        middle = float(np.sqrt(low * high))
        if occupied(middle) <= max_points:
            high = middle
        else:
            low = middle
    centroids, averaged = _voxel_centroids(points, colors, keys(high))
    return centroids, averaged, high


def _voxel_centroids(
    points: NDArray[np.float64], colors: NDArray[np.uint8] | None, keys: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.uint8] | None]:
    _, voxel, counts = np.unique(keys, return_inverse=True, return_counts=True)
    voxel = voxel.ravel()

    def mean(values: NDArray[Any]) -> NDArray[np.float64]:
        sums = [np.bincount(voxel, weights=values[:, i], minlength=len(counts)) for i in range(3)]
        return np.column_stack(sums) / counts[:, None]

    averaged = None if colors is None else np.rint(mean(colors.astype(np.float64))).astype(np.uint8)
    return mean(points), averaged
