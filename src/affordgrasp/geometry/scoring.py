"""Affordance-constrained grasp regions (thesis 5.1): where to hold an object, given what it is for.

An object to contain (a cup, a bowl) is held on the central band of slabs along its vertical
(:mod:`affordgrasp.geometry.slabs`), away from both its opening and its base; the band's dense
candidates are split into sectors about the vertical, so each region is reachable from one side.
Any other object is held on the dense regions of :mod:`affordgrasp.geometry.regions`. Either way
the regions are ranked by::

    score = density x affordance_fit x clearance x opening

(see :class:`ScoringOptions`). Whether the object is to contain is the caller's to say, as a
bool: the affordance comes from reasoning about the object, not from its geometry.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp.errors import InputError
from affordgrasp.geometry.hand import HandProfile
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.geometry.poses import GraspPose, PoseOptions, hand_poses
from affordgrasp.geometry.regions import GraspRegion, RegionOptions, find_regions
from affordgrasp.geometry.slabs import SlabOptions, central_slabs, sector_indices, slab_indices, vertical_axis
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.geometry.triangulation import GraspCandidates

__all__ = ["ConstrainedGrasps", "RankedRegion", "ScoringOptions", "constrained_grasps"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScoringOptions:
    """How a region's score combines density, affordance, clearance and the hand's opening.

    ``score = density x affordance_fit x clearance x opening``, each factor in [0, 1]:

    * density: the region's geometric score (:mod:`affordgrasp.geometry.regions`);
    * affordance_fit: the share of the region's candidates in the slabs the affordance allows
      (all slabs for objects that are not to contain);
    * clearance: the region centroid's height above the support over ``clearance_m``, at
      most 1 -- a hand cannot close its fingers under a candle standing on a table (thesis
      table 5.3); 1 without a support plane;
    * opening: 1 when the hand can close there -- its opening fits the object, and its body
      and fingers clear the object and the support from the pre-grasp pose on
      (``GraspPose.feasible``, :mod:`affordgrasp.geometry.poses`) -- ``infeasible_factor`` if not.

    Attributes
    ----------
    clearance_m : float
        Height above the support from which a grasp is unhindered, metres (about two finger
        widths of the iCub hand, whose fingers are 13 mm across).
    infeasible_factor : float
        Score factor of a region where the hand cannot close (too wide, or the hand would run
        into the object or the support). Small: such a grasp fails whatever its density, so it
        comes after every feasible one unless it is some fifty times denser.
    contain_affordance : str
        The affordance whose objects are grasped on the central band (thesis: to contain); a
        caller that finds it holds for the object passes ``contain=True`` to
        :func:`constrained_grasps`.
    """

    clearance_m: float = 0.025
    infeasible_factor: float = 0.02
    contain_affordance: str = "to_contain"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.clearance_m) and self.clearance_m > 0):
            raise InputError(f"expected clearance_m as a positive number of metres, got {self.clearance_m!r}")
        if not 0.0 <= self.infeasible_factor <= 1.0:
            raise InputError(f"expected infeasible_factor in [0, 1], got {self.infeasible_factor!r}")


@dataclass(frozen=True, eq=False)
class RankedRegion:
    """A grasp region with its hand pose and the factors of its score (see :class:`ScoringOptions`).

    Attributes
    ----------
    region, pose
        The region and the hand pose placed on its anchor, cloud frame.
    score
        ``density * affordance_fit * clearance * opening``.
    density, affordance_fit, clearance, opening
        The factors, each in [0, 1].
    height_m
        Height of the region's centroid above the support plane, metres; None without one.
    slabs
        The slabs the region's candidates lie in, ascending (0 at the bottom).
    """

    region: GraspRegion
    pose: GraspPose
    score: float
    density: float
    affordance_fit: float
    clearance: float
    opening: float
    height_m: float | None
    slabs: tuple[int, ...]

    def to_dict(self, rank: int) -> dict[str, Any]:
        """JSON-ready values of the region ranked ``rank`` (1 for the best): score, factors,
        centroid (m), size, height (m), slabs and pose."""
        return {
            "rank": rank,
            "score": self.score,
            "factors": {"density": self.density, "affordance_fit": self.affordance_fit,
                        "clearance": self.clearance, "opening": self.opening},
            "centroid_m": self.region.centroid_m.tolist(),
            "n_points": self.region.n_points,
            "height_m": self.height_m,
            "slabs": list(self.slabs),
            "pose": self.pose.to_dict(),
        }


@dataclass(frozen=True, eq=False)
class ConstrainedGrasps:
    """Grasp regions before and after the affordance constraint, each list best first.

    ``before`` are the thesis's dense regions ranked by density alone: their other factors
    are reported (their ``opening`` is always 1) but do not rank them.

    ``vertical`` is the axis the slabs follow ((3,) unit vector, cloud frame), ``slab_of`` the
    slab of every candidate ((n,) int), ``band`` the slabs allowed after the constraint (all of
    them for objects that are not to contain), ``reason`` one line on what was done.
    """

    before: tuple[RankedRegion, ...]
    after: tuple[RankedRegion, ...]
    vertical: NDArray[np.float64]
    slab_of: NDArray[np.int64]
    band: tuple[int, ...]
    contain: bool
    reason: str


def _region_poses(regions: Sequence[GraspRegion], superquadric: Superquadric, hand: HandProfile,
                  plane: SupportPlane | None, frame_id: str, cloud_m: NDArray[np.float64],
                  pose_options: PoseOptions) -> tuple[GraspPose, ...]:
    if not regions:
        return ()
    return tuple(hand_poses(np.array([r.anchor_m for r in regions]), superquadric, hand, frame_id=frame_id,
                            support_plane=plane, cloud_m=cloud_m, options=pose_options))


def _ranked(regions: Sequence[GraspRegion], poses: Sequence[GraspPose], slab_of: NDArray[np.int64],
            band: tuple[int, ...], plane: SupportPlane | None, scoring: ScoringOptions) -> tuple[RankedRegion, ...]:
    if not regions:
        return ()
    centroids = np.array([r.centroid_m for r in regions])
    heights = None if plane is None else plane.signed_distance(centroids)
    allowed = np.isin(slab_of, band)
    out = []
    for k, (region, pose) in enumerate(zip(regions, poses, strict=True)):
        fit = float(allowed[region.point_indices].mean())
        clearance = 1.0 if heights is None else float(np.clip(heights[k] / scoring.clearance_m, 0.0, 1.0))
        opening = 1.0 if pose.feasible else scoring.infeasible_factor
        out.append(RankedRegion(region, pose, region.score * fit * clearance * opening, region.score, fit, clearance,
                                opening, None if heights is None else float(heights[k]),
                                tuple(int(s) for s in np.unique(slab_of[region.point_indices]))))
    return tuple(sorted(out, key=lambda r: -r.score))


def constrained_grasps(candidates: GraspCandidates, superquadric: Superquadric, hand: HandProfile, *,
                       contain: bool, support_plane: SupportPlane | None = None, up: ArrayLike | None = None,
                       frame_id: str = "cloud", cloud_m: ArrayLike | None = None,
                       region_options: RegionOptions = RegionOptions(),
                       slab_options: SlabOptions = SlabOptions(), pose_options: PoseOptions = PoseOptions(),
                       scoring: ScoringOptions = ScoringOptions()) -> ConstrainedGrasps:
    """Regions before the affordance constraint (dense regions, ranked by density) and after it
    (objects to contain: dense candidates of the central band, split into sectors about the
    vertical so each is reachable from one side; others: the dense regions; both ranked by the
    combined score of :class:`ScoringOptions`).

    Parameters
    ----------
    candidates
        Grasp candidates on ``superquadric``, cloud frame.
    superquadric
        The object model, cloud frame.
    hand
        The end-effector the poses are for.
    contain
        Whether the object is to contain (``ScoringOptions.contain_affordance`` holds for it).
    support_plane
        The surface the object rests on: it gives the vertical, the clearance and keeps the
        hand above it. None when unknown.
    up
        (3,) which way is up in the cloud frame, used for the vertical when there is no
        support plane (see :func:`~affordgrasp.geometry.slabs.vertical_axis`).
    frame_id
        Name of the cloud frame, copied into the poses.
    cloud_m
        (n, 3) metres, cloud frame: the object's points the hand must not run into (e.g. the
        observed cloud); None for the candidates' points (the model's surface samples and the
        observed points on it).
    """
    if support_plane is None and up is None:
        logger.warning("no support plane and no 'up' direction: the slabs follow the superquadric's z axis")
    vertical = vertical_axis(superquadric, support_plane=support_plane, up=up)
    slab_of = slab_indices(candidates.points_m, vertical, n_slabs=slab_options.n_slabs)
    sectors = sector_indices(candidates.points_m, superquadric.translation, vertical,
                             sector_rad=slab_options.sector_rad)
    relaxed = replace(region_options, min_points=0)
    every = tuple(range(slab_options.n_slabs))
    dense = find_regions(candidates, options=region_options)
    if not dense:  # no dense spot anywhere: every candidate may hold the hand, one side at a time
        dense = find_regions(candidates, options=relaxed, groups=sectors)
    band, regions = every, ()
    reason = "not to contain: dense regions, ranked by the combined score"
    if contain:
        band = central_slabs(slab_options)
        within = np.isin(slab_of, band)
        regions = find_regions(candidates, options=region_options, within=within, groups=sectors)
        reason = f"to contain: dense candidates of the central slabs {band[0]}-{band[-1]} of {slab_options.n_slabs}"
        if not regions:  # no dense spot on the band: every band candidate may hold the hand
            regions = find_regions(candidates, options=relaxed, within=within, groups=sectors)
            reason = (f"to contain: no dense spot on the central slabs {band[0]}-{band[-1]}, "
                      "so every candidate there was allowed")
    # One call poses both lists: its cost is mostly per call, not per region.
    obstacles = candidates.points_m if cloud_m is None else np.asarray(cloud_m, dtype=np.float64)
    poses = _region_poses(dense + regions, superquadric, hand, support_plane, frame_id, obstacles, pose_options)
    dense_poses, poses = poses[: len(dense)], poses[len(dense):]
    # The thesis's regions: ranked by density alone, the other factors reported but not applied.
    before = _ranked(dense, dense_poses, slab_of, every, support_plane,
                     replace(scoring, infeasible_factor=1.0))
    before = tuple(sorted(before, key=lambda r: -r.density))
    if not contain:
        after = _ranked(dense, dense_poses, slab_of, every, support_plane, scoring)
    else:
        after = _ranked(regions, poses, slab_of, band, support_plane, scoring)
    return ConstrainedGrasps(before, after, vertical, slab_of, band, bool(contain), reason)
