"""Grasp regions (thesis 3.3): where grasp candidates are dense.

A candidate is *dense* when more than ``min_points`` candidates (itself included) lie
within a ball of diameter ``diameter_m`` around it; the thesis uses 15 points in 10 mm.
Dense candidates closer than ``link_radius_m`` to each other are linked, and each connected
component of that graph is one :class:`GraspRegion`.

Score
-----
Each region gets a score in ``(0, 1]``, the product of two shares::

    score = (n_points / n_dense) * (mean_density / max_density)

``n_dense`` is the number of dense candidates over all regions and ``max_density`` the
largest neighbour count of any candidate, so the first factor says how much of the dense
surface the region holds and the second how dense it is compared with the densest spot.
Both are invariant to rigid motions of the cloud. The score is geometry only; affordance
and clearance terms are combined with it, not folded into it (:mod:`affordgrasp.geometry.scoring`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from affordgrasp.errors import InputError
from affordgrasp.geometry.triangulation import GraspCandidates, close_pairs

__all__ = ["RegionOptions", "GraspRegion", "find_regions", "candidate_density"]


@dataclass(frozen=True)
class RegionOptions:
    """The density rule and the clustering of dense candidates.

    Attributes
    ----------
    diameter_m
        Diameter of the ball in which neighbours are counted, metres (thesis: 10 mm).
    min_points
        A candidate is dense when its ball holds *more* than this many candidates,
        itself included (thesis: 15).
    link_radius_m
        Dense candidates closer than this (metres) belong to the same region.
    """

    diameter_m: float = 0.010
    min_points: int = 15
    link_radius_m: float = 0.005

    def __post_init__(self) -> None:
        for name in ("diameter_m", "link_radius_m"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise InputError(f"expected {name} as a positive number of metres, got {value!r}")
        if not (isinstance(self.min_points, int | np.integer) and self.min_points >= 0):
            raise InputError(f"expected min_points as a non-negative integer, got {self.min_points!r}")


@dataclass(frozen=True, eq=False)
class GraspRegion:
    """One connected patch of dense candidates.

    Attributes
    ----------
    centroid_m
        (3,) float, metres, cloud frame: mean of the region's candidates (it may lie
        inside the object for a curved patch, and near the centre for a patch round it).
    anchor_m
        (3,) float, metres, cloud frame: the region's candidate nearest its centroid, on the
        surface; where a hand is placed.
    point_indices
        (n_points,) int: indices into ``GraspCandidates.points_m``, ascending.
    n_points
        Number of candidates in the region.
    mean_density
        Mean neighbour count (candidates per ball of ``diameter_m``) over the region.
    score
        Geometric quality in ``(0, 1]``, see the module docstring.
    """

    centroid_m: NDArray[np.float64]
    anchor_m: NDArray[np.float64]
    point_indices: NDArray[np.int64]
    n_points: int
    mean_density: float
    score: float

    def __post_init__(self) -> None:
        self.centroid_m.setflags(write=False)
        self.anchor_m.setflags(write=False)
        self.point_indices.setflags(write=False)


def candidate_density(points_m: NDArray[np.float64], *, diameter_m: float) -> NDArray[np.int64]:
    """(n,) int: number of points within ``diameter_m / 2`` of each point, itself included."""
    points = np.asarray(points_m, dtype=np.float64)
    pairs = close_pairs(points, diameter_m / 2)
    return np.bincount(pairs.ravel(), minlength=len(points)) + 1


def find_regions(
    candidates: GraspCandidates,
    *,
    options: RegionOptions = RegionOptions(),
    within: NDArray[np.bool_] | None = None,
    groups: NDArray[np.int64] | None = None,
) -> tuple[GraspRegion, ...]:
    """Dense patches of grasp candidates, best score first.

    ``within`` ((n,) bool) limits regions to some candidates (density is still counted over
    all of them: it is a property of the surface); ``groups`` ((n,) int) lets only candidates
    of the same group join one region (e.g. sectors about the object's axis). Returns an empty
    tuple when no candidate passes the density rule. Ties in score are broken by size, then
    by the lowest candidate index, so the order is deterministic.
    """
    points = candidates.points_m
    for name, value in (("within", within), ("groups", groups)):
        if value is not None and np.shape(value) != (len(points),):
            raise InputError(f"expected {name} with one entry per candidate ({len(points)}), got shape {np.shape(value)}")
    density = np.bincount(candidates.close_pairs(options.diameter_m / 2).ravel(), minlength=len(points)) + 1
    is_dense = density > options.min_points
    if within is not None:
        is_dense &= np.asarray(within, dtype=bool)
    dense = np.flatnonzero(is_dense)
    if dense.size == 0:
        return ()

    pairs = candidates.close_pairs(options.link_radius_m)
    linked = is_dense[pairs[:, 0]] & is_dense[pairs[:, 1]]
    if groups is not None:
        groups = np.asarray(groups)
        linked &= groups[pairs[:, 0]] == groups[pairs[:, 1]]
    links = pairs[linked]
    position = np.cumsum(is_dense) - 1  # candidate index -> index among the dense ones
    graph = coo_matrix(
        (np.ones(len(links), dtype=np.int8), (position[links[:, 0]], position[links[:, 1]])),
        shape=(dense.size, dense.size),
    )
    n_regions, labels = connected_components(graph, directed=False)

    counts = np.bincount(labels, minlength=n_regions)
    sums = np.stack([np.bincount(labels, points[dense, k], n_regions) for k in range(3)], axis=1)
    centroids = sums / counts[:, None]
    mean_density = np.bincount(labels, density[dense], n_regions) / counts
    scores = (counts / dense.size) * (mean_density / density.max())

    order = np.argsort(labels, kind="stable")
    members = np.split(dense[order], np.cumsum(counts)[:-1])
    first_index = np.array([m[0] for m in members])
    # Each region's member nearest its centroid: sort the members by region, then distance.
    offset = points[dense] - centroids[labels]
    nearest_first = np.lexsort((np.einsum("ij,ij->i", offset, offset), labels))
    anchors = points[dense[nearest_first[np.concatenate([[0], np.cumsum(counts)[:-1]])]]]
    ranking = np.lexsort((first_index, -counts, -scores))
    return tuple(
        GraspRegion(
            centroid_m=centroids[r],
            anchor_m=anchors[r],
            point_indices=members[r],
            n_points=int(counts[r]),
            mean_density=float(mean_density[r]),
            score=float(scores[r]),
        )
        for r in ranking
    )
