"""The support plane of a frame followed from the frame before, instead of searched for.

A camera that follows an object sees the same table from one frame to the next, a few
millimetres and a degree or two apart: refitting the last plane near where it was costs a
fraction of a RANSAC search and lands on the same table. :func:`follow_plane` gives up (and the
caller searches) when the plane it finds holds much less of the view, turned too far, or fails
the tests RANSAC's candidates pass.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.preprocess.options import PreprocessOptions

__all__ = ["follow_plane", "plane_share"]


def plane_share(points_m: NDArray[np.float64], plane: SupportPlane, options: PreprocessOptions) -> float:
    """The share of ``points_m`` ((n, 3) metres) within the plane band of ``plane``."""
    return float(np.mean(np.abs(plane.signed_distance(points_m)) < options.plane_distance_m))


_FOLLOW_POINTS = 2000


def follow_plane(points_m: NDArray[np.float64], viewpoint_m: NDArray[np.float64], last: SupportPlane,
                 last_share: float, options: PreprocessOptions, *, search_m: float, max_turn_rad: float,
                 max_share_drop: float) -> tuple[SupportPlane | None, str]:
    """The support plane of this frame's ``points_m`` ((n, 3) metres) followed from the last
    frame's ``last`` (which held the share ``last_share`` of its points), its normal towards
    ``viewpoint_m``; or None and why not.

    Tukey-weighted least squares on the points within a shrinking band of the current
    estimate (``search_m`` metres, halved down to twice the plane's band): the table dominates
    the band, the few object points in it lose their weight as the band narrows. Then the
    inliers are refined as RANSAC's best candidate is (SVD) and tested: as large as the last
    frame's plane (less ``max_share_drop`` of it), turned by at most ``max_turn_rad``, seen
    steeply enough, with most off-plane points on the viewpoint's side: the tests RANSAC's
    candidates pass. The evidence that it is a support and not a face of the object
    (:func:`~affordgrasp.preprocess.plane.support_evidence`) is the last frame's: a plane this
    close to it, holding as much of the view, is the same table.
    """
    band = options.plane_distance_m
    normal, offset = last.normal, last.offset_m
    width = search_m
    # Every k-th point steers the estimate (a few thousand pin a plane far below the band);
    # all of them make the inliers.
    sample = points_m[:: max(1, len(points_m) // _FOLLOW_POINTS)]
    while True:
        distance = sample @ normal + offset
        near = np.abs(distance) < width
        if np.count_nonzero(near) < options.min_plane_points:
            return None, f"fewer than {options.min_plane_points} points within {width * 1e3:g} mm of it"
        weights = (1.0 - (distance[near] / width) ** 2) ** 2
        centroid = weights @ sample[near] / weights.sum()
        offsets = sample[near] - centroid
        normal = np.linalg.eigh((offsets * weights[:, None]).T @ offsets)[1][:, 0]
        offset = -float(normal @ centroid)
        if width <= 2 * band:
            break
        width = max(width / 2, 2 * band)
    distance = points_m @ normal + offset
    members = np.abs(distance) < band
    n, n_members = len(points_m), int(np.count_nonzero(members))
    if n_members < options.min_plane_points:
        return None, f"{n_members} points within {band * 1e3:g} mm of it"
    centroid = points_m[members].mean(axis=0)
    normal = np.linalg.svd(points_m[members] - centroid, full_matrices=False)[2][-1]
    offset = -float(normal @ centroid)
    height = float(normal @ viewpoint_m + offset)
    if height < 0:
        normal, offset, height = -normal, -offset, -height
    distance = points_m @ normal + offset
    members = np.abs(distance) < band
    share = float(np.mean(members))
    turn = math.acos(float(np.clip(normal @ last.normal, -1.0, 1.0)))
    n_off = n - int(np.count_nonzero(members))
    above = int(np.count_nonzero(distance >= band))
    least = max(options.min_plane_fraction, (1.0 - max_share_drop) * last_share)
    if share < least:
        return None, f"{share:.1%} of the points within {band * 1e3:g} mm of it (< {least:.1%})"
    if turn > max_turn_rad:
        return None, f"it turned {math.degrees(turn):.1f} deg (> {math.degrees(max_turn_rad):g})"
    if height < math.sin(math.radians(options.min_view_angle_deg)) * float(np.linalg.norm(viewpoint_m - centroid)):
        return None, f"it is seen at less than {options.min_view_angle_deg:g} deg from the viewpoint"
    if above <= options.min_viewpoint_side_fraction * n_off:
        return None, f"{above} of the {n_off} points off it are on the viewpoint's side"
    plane = SupportPlane(normal=normal, offset_m=offset)
    return plane, (f"plane with {share:.1%} of the points within {band * 1e3:g} mm: normal "
                   f"({plane.normal[0]:.3f}, {plane.normal[1]:.3f}, {plane.normal[2]:.3f}), offset "
                   f"{plane.offset_m:.3f} m; the previous frame's plane followed (turned "
                   f"{math.degrees(turn):.1f} deg), no RANSAC search")
