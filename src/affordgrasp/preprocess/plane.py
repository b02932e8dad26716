"""The support-plane search: vectorised RANSAC over point triplets, refined by least squares.

Every hypothesis is drawn at once from ``rng`` and scored, in batches until
``ransac_confidence`` is reached, on a random subset of the points. A plane is a support only
if it holds at least ``min_plane_fraction`` of the points, is seen from the viewpoint at an
angle of at least ``min_view_angle_deg``, *and* most of the points off it
(``min_viewpoint_side_fraction``) lie on the viewpoint's side, as an object standing on a table
does; a face of the object itself has the rest of the object behind it. The best such plane is
refined by least squares (SVD of its inliers) and must pass the same test again.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.preprocess.options import PreprocessOptions

__all__ = ["find_support_plane", "ransac_draws"]


def find_support_plane(
    points: NDArray[np.float64],
    viewpoint: NDArray[np.float64],
    options: PreprocessOptions,
    rng: np.random.Generator,
) -> tuple[SupportPlane | None, str]:
    """The support plane of ``points`` seen from ``viewpoint`` (both metres, one frame; points
    (n, 3), viewpoint (3,)), its normal towards the viewpoint, or None; and the step's detail
    line, which says why when there is none."""
    n = len(points)
    band = options.plane_distance_m
    triplets = rng.integers(0, n, size=(options.ransac_iterations, 3))
    anchors = points[triplets[:, 0]]
    normals = np.cross(points[triplets[:, 1]] - anchors, points[triplets[:, 2]] - anchors)
    lengths = np.linalg.norm(normals, axis=1)
    usable = lengths > 0
    if not usable.any():
        return None, f"no support plane: all {len(triplets)} point triplets drawn are collinear"
    normals, anchors = normals[usable] / lengths[usable, None], anchors[usable]
    offsets = -np.einsum("ij,ij->i", normals, anchors)
    scorers = points if n <= options.ransac_score_points else points[
        rng.choice(n, options.ransac_score_points, replace=False)]
    batches: list[_PlaneTests] = []
    best_share = 0.0
    for first in range(0, len(normals), _RANSAC_BATCH):
        part = slice(first, first + _RANSAC_BATCH)
        batches.append(_test_supports(scorers, normals[part], offsets[part], anchors[part], viewpoint, options))
        held = batches[-1].inliers[batches[-1].supports]
        best_share = max(best_share, held.max(initial=0) / len(scorers))
        if first + _RANSAC_BATCH >= ransac_draws(best_share, options.ransac_confidence):
            break
    tests = _PlaneTests(*(np.concatenate(column) for column in zip(*batches, strict=True)))
    tried = f"{len(tests.supports)} of {len(normals)} hypotheses"
    if not tests.supports.any():
        return None, f"no support plane: {_why_no_support(tests, len(scorers), options)} ({tried})"

    best = int(np.argmax(np.where(tests.supports, tests.inliers, -1)))
    members = points[np.abs(points @ tests.normals[best] + tests.offsets[best]) < band]
    centroid = members.mean(axis=0)
    normal = np.linalg.svd(members - centroid, full_matrices=False)[2][-1]
    # The refined plane must pass the same test, on every point: a hypothesis through noisy
    # points can put an obliquely seen face on the wrong side of the viewpoint.
    refined = _test_supports(points, normal[None], np.array([-normal @ centroid]), centroid[None], viewpoint, options)
    if not refined.supports[0]:
        reason = _why_no_support(refined, n, options)
        return None, f"no support plane: the best candidate, refined by least squares, fails: {reason}"
    plane = SupportPlane(normal=refined.normals[0], offset_m=float(refined.offsets[0]))
    return plane, (
        f"plane with {refined.inliers[0] / n:.1%} of the points within {band * 1e3:g} mm: normal "
        f"({plane.normal[0]:.3f}, {plane.normal[1]:.3f}, {plane.normal[2]:.3f}), "
        f"offset {plane.offset_m:.3f} m ({tried})"
    )


# Plane hypotheses scored between two checks of the RANSAC stopping bound.
_RANSAC_BATCH = 64


def ransac_draws(share: float, confidence: float) -> float:
    """Hypotheses after which a plane holding ``share`` of the points has been drawn (three of
    its points at once) with probability ``confidence``; infinite for a share of 0."""
    if share <= 0.0:
        return np.inf
    all_inliers = share**3
    return 1.0 if all_inliers >= 1.0 else float(np.log1p(-confidence) / np.log1p(-all_inliers))


class _PlaneTests(NamedTuple):
    """Per plane (row): the verdict, its inlier count, the plane flipped so the viewpoint is on
    its positive side (normal, offset), whether it is large enough and seen steeply enough."""

    supports: NDArray[np.bool_]
    inliers: NDArray[np.int64]
    normals: NDArray[np.float64]
    offsets: NDArray[np.float64]
    large: NDArray[np.bool_]
    steep: NDArray[np.bool_]


def _test_supports(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    offsets: NDArray[np.float64],
    anchors: NDArray[np.float64],
    viewpoint: NDArray[np.float64],
    options: PreprocessOptions,
) -> _PlaneTests:
    """Which planes (one per row) could be the support, as seen from the viewpoint.
    ``anchors`` are points on each plane."""
    height = normals @ viewpoint + offsets
    sign = np.where(height < 0, -1.0, 1.0)
    normals, offsets = normals * sign[:, None], offsets * sign
    sight = np.linalg.norm(anchors - viewpoint, axis=1)
    steep = np.abs(height) >= np.sin(np.radians(options.min_view_angle_deg)) * sight
    inliers, above = _count_sides(
        points, normals, offsets, options.plane_distance_m, options.ransac_chunk_elements
    )
    # The three points that drew a plane always lie on it: a tiny cloud needs more than that.
    large = (inliers >= options.min_plane_fraction * len(points)) & (inliers >= options.min_plane_points)
    in_front = above > options.min_viewpoint_side_fraction * (len(points) - inliers)
    return _PlaneTests(large & steep & in_front, inliers, normals, offsets, large, steep)


def _why_no_support(tests: _PlaneTests, n_points: int, options: PreprocessOptions) -> str:
    """Why none of the tested planes (over ``n_points`` points) is a support."""
    if not tests.large.any():
        return (f"the largest plane holds {tests.inliers.max(initial=0) / n_points:.1%} of the points "
                f"(< {options.min_plane_fraction:.0%})")
    if not (tests.large & tests.steep).any():
        return (f"every plane holding >= {options.min_plane_fraction:.0%} of the points is seen at "
                f"less than {options.min_view_angle_deg:g} deg from the viewpoint")
    return (f"every plane holding >= {options.min_plane_fraction:.0%} of the points has at most "
            f"{options.min_viewpoint_side_fraction:.0%} of the others on the viewpoint's side "
            f"(a face of the object)")


def _count_sides(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    offsets: NDArray[np.float64],
    band: float,
    chunk_elements: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Per plane: points within ``band`` of it, and points farther than that on its positive side.

    Distances are computed in float32 (the many-planes scoring is memory-bound): its rounding,
    well under a micrometre for coordinates of a few metres, is far below any band.
    """
    inliers = np.zeros(len(normals), dtype=np.int64)
    above = np.zeros(len(normals), dtype=np.int64)
    rows = max(1, chunk_elements // max(1, len(normals)))
    points32, normals32, offsets32 = (a.astype(np.float32) for a in (points, normals.T, offsets))
    for start in range(0, len(points), rows):
        distance = points32[start : start + rows] @ normals32 + offsets32
        # |d| < band is d > -band without d >= band: two comparisons instead of three passes.
        beyond = np.count_nonzero(distance > -band, axis=0)
        far = np.count_nonzero(distance >= band, axis=0)
        inliers += beyond - far
        above += far
    return inliers, above
