"""The object standing on the table of a whole-scene cloud, found by geometry alone.

A Cornell grasping cloud (:mod:`affordgrasp.datasets.cornell`) shows the whole scene, one
object on a table. :func:`segment_object` finds the table as the support plane the pipeline's
pre-processing finds (RANSAC, :func:`affordgrasp.preprocess.preprocess`); of the points between
``min_height_m`` and ``max_height_m`` above it, the largest Euclidean cluster (occupied cells
of a ``cluster_voxel_m`` grid linked within ``link_radius_m``, connected components of that
graph) is the object. No label of the data set is used.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp.errors import DegenerateCloudError, InputError
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.geometry.triangulation import close_pairs
from affordgrasp.preprocess import PreprocessOptions, preprocess

__all__ = ["ObjectSegment", "SegmentationOptions", "segment_object"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SegmentationOptions:
    """Thresholds of :func:`segment_object`.

    Attributes
    ----------
    plane_distance_m
        Half-width of the band around a RANSAC plane holding its inliers, metres.
    ransac_iterations, ransac_score_points
        Plane hypotheses, and the most points that score them (as in
        :class:`~affordgrasp.preprocess.PreprocessOptions`).
    min_plane_fraction
        Least share of the scene's points the table must hold.
    min_viewpoint_side_fraction
        Share of the points off the table that must lie on the camera's side of it. Lower
        than for an object's crop: in a whole scene the floor beyond the table's edge lies
        below the table, so only the largest plane seen from above is asked for.
    max_scene_extent_m
        Largest extent of the whole scene, metres (the unit check of the pre-processing).
    min_height_m
        Points less than this above the table are the table (sensor noise), metres.
    max_height_m
        Points more than this above the table are background (walls, the robot), metres;
        well above the household objects of the data set.
    link_radius_m
        Points closer than this are one cluster, metres: several pixel spacings of a Kinect
        at a metre, since on an object's steep sides, seen almost edge-on from above,
        neighbouring pixels lie far apart.
    cluster_voxel_m
        Clusters are linked between the occupied cells of a grid this fine (metres), so the
        cost does not grow with the density of the cloud; well below ``link_radius_m``.
    min_object_points
        The largest cluster must have at least this many points to be the object.
    """

    plane_distance_m: float = 0.005
    ransac_iterations: int = 1000
    ransac_score_points: int = 5000
    min_plane_fraction: float = 0.2
    min_viewpoint_side_fraction: float = 0.0
    max_scene_extent_m: float = 20.0
    min_height_m: float = 0.008
    max_height_m: float = 0.5
    link_radius_m: float = 0.015
    cluster_voxel_m: float = 0.004
    min_object_points: int = 100

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_height_m < self.max_height_m:
            raise InputError(f"expected 0 <= min_height_m < max_height_m, got {self.min_height_m} and "
                             f"{self.max_height_m}")
        if not 0 < self.cluster_voxel_m < self.link_radius_m:
            raise InputError(f"expected 0 < cluster_voxel_m < link_radius_m, got {self.cluster_voxel_m} and "
                             f"{self.link_radius_m}")
        if self.min_object_points < 1:
            raise InputError(f"expected min_object_points >= 1, got {self.min_object_points}")

    def preprocess_options(self) -> PreprocessOptions:
        """The pre-processing that finds the table: plane search only, metres, every point kept."""
        return PreprocessOptions(
            units="m", max_extent_m=self.max_scene_extent_m, plane_distance_m=self.plane_distance_m,
            ransac_iterations=self.ransac_iterations, ransac_score_points=self.ransac_score_points,
            min_plane_fraction=self.min_plane_fraction, min_viewpoint_side_fraction=self.min_viewpoint_side_fraction,
            remove_outliers=False, max_points=None, require_volume=False)


@dataclass(frozen=True, eq=False)
class ObjectSegment:
    """The object :func:`segment_object` found.

    Attributes
    ----------
    indices
        (k,) int64, ascending: rows of the input points that are the object.
    support_plane
        The table, normal towards the camera, metres.
    n_candidates
        Points between the height limits above the table.
    n_clusters
        Clusters among them; the largest is the object.
    """

    indices: NDArray[np.int64]
    support_plane: SupportPlane
    n_candidates: int
    n_clusters: int

    def __post_init__(self) -> None:
        self.indices.setflags(write=False)


def segment_object(points_m: ArrayLike, *, viewpoint_m: ArrayLike,
                   options: SegmentationOptions = SegmentationOptions(),
                   rng: np.random.Generator) -> ObjectSegment:
    """The object standing on the table of a scene, by geometry alone.

    Parameters
    ----------
    points_m
        (n, 3) float, metres, any frame: the whole scene (NaN rows are never the object).
    viewpoint_m
        (3,) the camera centre in the same frame: which side of the table is up.
    options
        Thresholds, see :class:`SegmentationOptions`.
    rng
        RANSAC's randomness.

    Raises
    ------
    DegenerateCloudError
        No support plane is found, or no cluster of ``min_object_points`` stands on it.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    points = np.asarray(points_m, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"expected points as an (n, 3) array, got shape {points.shape}")
    finite = np.all(np.isfinite(points), axis=1)
    try:
        found = preprocess(points[finite], viewpoint=viewpoint_m, options=options.preprocess_options(), rng=rng)
    except DegenerateCloudError as exc:  # e.g. nothing left once the table is gone
        raise DegenerateCloudError(f"expected an object standing on a table, got none: {exc}") from None
    plane = found.support_plane
    if plane is None:
        detail = next(s.detail for s in found.steps if s.name == "support_plane")
        raise DegenerateCloudError(f"expected a table under the object, got {detail}")
    height = plane.signed_distance(points)
    candidates = np.flatnonzero(finite & (height >= options.min_height_m) & (height <= options.max_height_m))
    if len(candidates) < options.min_object_points:
        raise DegenerateCloudError(
            f"expected at least {options.min_object_points} points {1e3 * options.min_height_m:g}-"
            f"{1e3 * options.max_height_m:g} mm above the table, got {len(candidates)}")
    cells, cell_of = np.unique(np.floor(points[candidates] / options.cluster_voxel_m).astype(np.int64), axis=0,
                               return_inverse=True)
    centres = (cells + 0.5) * options.cluster_voxel_m
    pairs = close_pairs(centres, options.link_radius_m)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(cells),) * 2)
    n_clusters, cell_labels = connected_components(graph, directed=False)
    labels = cell_labels[cell_of.ravel()]
    sizes = np.bincount(labels, minlength=n_clusters)
    largest = int(np.argmax(sizes))
    if sizes[largest] < options.min_object_points:
        raise DegenerateCloudError(
            f"expected a cluster of at least {options.min_object_points} points on the table, got "
            f"{n_clusters} clusters of at most {sizes[largest]}")
    logger.debug("object: %d of %d points above the table, %d clusters", sizes[largest], len(candidates),
                 n_clusters)
    return ObjectSegment(candidates[labels == largest], plane, len(candidates), int(n_clusters))
