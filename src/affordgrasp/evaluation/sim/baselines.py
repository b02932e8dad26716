"""Grasps to execute for one view: the product's, and three baselines, all in the table frame.

Methods
-------
``after``
    The product's regions after the affordance constraint, best first (their poses as given).
``before``
    The product's dense regions before it, ranked by density alone (thesis 5.1).
``random``
    Candidates drawn uniformly from the product's grasp candidates, each posed by the same
    rule as the product's regions (:func:`~affordgrasp.geometry.poses.hand_poses`).
``density_camera``
    The thesis's dense regions with the hand oriented as the thesis did by hand: the approach
    along the camera's optical axis, the tool centre point on the region's centroid and the
    fingers closing level (perpendicular to the approach and to the table's vertical).
``antipodal``
    Model-free antipodal sampling on the cloud (Dex-Net / GPD style): surface normals from the
    ``k`` nearest neighbours (PCA, turned towards the camera), point pairs at most the hand's
    opening apart whose connecting line lies inside both friction cones (half-angle
    ``atan(friction)``); the tool centre point at the pair's midpoint, the fingers closing along
    the pair and the approach, of those normal to it, the one nearest the camera's line of sight
    that does not rise from below the table. Ranked by the larger of the two cone angles
    (smallest first), at least ``min_separation_m`` apart.
``after_centred``
    A diagnostic: the ``after`` grasps with the tool centre point moved along the approach onto
    the point of the line nearest the fitted superquadric's centre, the palm following (same
    region, same orientation, deeper).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from affordgrasp.errors import InputError
from affordgrasp.evaluation.sim.execute import SimGrasp
from affordgrasp.geometry.hand import HandProfile
from affordgrasp.geometry.poses import GraspPose, hand_poses
from affordgrasp.geometry.scoring import RankedRegion
from affordgrasp.pipeline.result import PredictionResult

__all__ = ["BASELINES", "METHODS", "AntipodalOptions", "antipodal_grasps", "view_grasps"]

#: The product's two lists, then the baselines, then the diagnostic.
METHODS = ("after", "before", "random", "density_camera", "antipodal", "after_centred")
BASELINES = ("random", "density_camera", "antipodal")


@dataclass(frozen=True)
class AntipodalOptions:
    """Settings of the antipodal sampler (see the module docstring)."""

    max_points: int = 1500
    neighbours: int = 15
    pairs: int = 4000
    friction: float = 0.4
    min_width_m: float = 0.005
    min_separation_m: float = 0.01
    approach_angles: int = 16

    def __post_init__(self) -> None:
        for name in ("max_points", "neighbours", "pairs", "approach_angles"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 3):
                raise InputError(f"expected {name} as an integer >= 3, got {value!r}")
        if not (np.isfinite(self.friction) and self.friction > 0):
            raise InputError(f"expected friction > 0, got {self.friction!r}")


def _to_table(pose_position: NDArray[np.float64], pose_rotation: NDArray[np.float64],
              cam2table: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    rotation, translation = cam2table[:3, :3], cam2table[:3, 3]
    return rotation @ pose_position + translation, rotation @ pose_rotation


def _grasp(position_m: NDArray[np.float64], rotation: NDArray[np.float64], method: str, rank: int,
           feasible: bool | None, width_m: float | None) -> SimGrasp:
    return SimGrasp(np.asarray(position_m, dtype=np.float64), Rotation.from_matrix(rotation).as_quat(), method, rank,
                    feasible, width_m)


def _from_poses(poses: list[GraspPose], cam2table: NDArray[np.float64], method: str) -> list[SimGrasp]:
    out = []
    for rank, pose in enumerate(poses, start=1):
        position, rotation = _to_table(pose.position_m, pose.rotation, cam2table)
        out.append(_grasp(position, rotation, method, rank, pose.feasible, pose.width_m))
    return out


def _centred(regions: tuple[RankedRegion, ...], result: PredictionResult, hand: HandProfile,
             cam2table: NDArray[np.float64]) -> list[SimGrasp]:
    centre = result.fitted.superquadric.translation
    out = []
    for rank, region in enumerate(regions, start=1):
        pose = region.pose
        tcp = pose.position_m + hand.grasp_depth_m * pose.approach
        deeper = max(float((centre - tcp) @ pose.approach), 0.0)
        position, rotation = _to_table(pose.position_m + deeper * pose.approach, pose.rotation, cam2table)
        out.append(_grasp(position, rotation, "after_centred", rank, pose.feasible, pose.width_m))
    return out


def _random(result: PredictionResult, hand: HandProfile, cam2table: NDArray[np.float64], k: int,
            rng: np.random.Generator) -> list[SimGrasp]:
    points = result.candidates.points_m
    if len(points) == 0:
        return []
    chosen = points[rng.choice(len(points), size=min(k, len(points)), replace=False)]
    sq = result.fitted.superquadric
    # A candidate on the superquadric's centre has no radial direction to pose along.
    chosen = chosen[np.linalg.norm(sq.obj_from_cloud(chosen) / sq.scale, axis=1) > 1e-6]
    poses = hand_poses(chosen, sq, hand, frame_id=result.frame_id, support_plane=result.fitted.support_plane)
    return _from_poses(list(poses), cam2table, "random")


def _density_camera(regions: tuple[RankedRegion, ...], hand: HandProfile, cam2table: NDArray[np.float64]
                    ) -> list[SimGrasp]:
    rotation_ct = cam2table[:3, :3]
    approach = rotation_ct[:, 2]  # the optical axis in the table frame
    level = np.cross(approach, [0.0, 0.0, 1.0])
    if np.linalg.norm(level) < 1e-9:  # looking straight down: any level direction closes
        level = np.array([1.0, 0.0, 0.0])
    closing = level / np.linalg.norm(level)
    rotation = np.column_stack([closing, np.cross(approach, closing), approach])
    out = []
    for rank, region in enumerate(regions, start=1):
        tcp = rotation_ct @ region.region.centroid_m + cam2table[:3, 3]
        out.append(_grasp(tcp - hand.grasp_depth_m * approach, rotation, "density_camera", rank, None, None))
    return out


def _normals(points: NDArray[np.float64], camera_m: NDArray[np.float64], neighbours: int) -> NDArray[np.float64]:
    """(n, 3) unit normals by PCA of the nearest neighbours, turned towards the camera."""
    _, index = cKDTree(points).query(points, k=min(neighbours, len(points)))
    local = points[index] - points[index].mean(axis=1, keepdims=True)
    _, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))
    normals = vectors[:, :, 0]
    flip = np.einsum("ij,ij->i", normals, camera_m - points) < 0
    normals[flip] *= -1
    return normals


def antipodal_grasps(points_m: NDArray[np.float64], camera_m: NDArray[np.float64], hand: HandProfile, *, k: int,
                     rng: np.random.Generator, options: AntipodalOptions = AntipodalOptions()) -> list[SimGrasp]:
    """Up to ``k`` antipodal grasps on ``points_m`` ((n, 3) table frame, metres) seen from
    ``camera_m`` (see the module docstring); the table's vertical is +z."""
    points = np.asarray(points_m, dtype=np.float64)
    if len(points) < options.neighbours:
        return []
    if len(points) > options.max_points:
        points = points[rng.choice(len(points), size=options.max_points, replace=False)]
    normals = _normals(points, camera_m, options.neighbours)
    first = rng.integers(0, len(points), size=options.pairs)
    second = rng.integers(0, len(points), size=options.pairs)
    line = points[second] - points[first]
    width = np.linalg.norm(line, axis=1)
    ok = (width >= options.min_width_m) & (width <= hand.max_opening_m)
    direction = line / np.where(width > 0, width, 1.0)[:, None]
    # Outward normals: the first contact's points away from the second, the second's away from the first.
    cos_first = -np.einsum("ij,ij->i", normals[first], direction)
    cos_second = np.einsum("ij,ij->i", normals[second], direction)
    cone = np.cos(np.arctan(options.friction))
    ok &= (cos_first >= cone) & (cos_second >= cone)
    worst = np.arccos(np.clip(np.minimum(cos_first, cos_second), -1.0, 1.0))
    order = [i for i in np.argsort(worst, kind="stable") if ok[i]]
    up = np.array([0.0, 0.0, 1.0])
    angles = np.linspace(0.0, 2 * np.pi, options.approach_angles, endpoint=False)
    chosen: list[SimGrasp] = []
    centres: list[NDArray[np.float64]] = []
    for i in order:
        centre = 0.5 * (points[first[i]] + points[second[i]])
        if any(np.linalg.norm(centre - c) < options.min_separation_m for c in centres):
            continue
        closing = direction[i]
        base = np.cross(closing, up if abs(closing @ up) < 0.9 else np.array([1.0, 0.0, 0.0]))
        base /= np.linalg.norm(base)
        other = np.cross(closing, base)
        approaches = np.cos(angles)[:, None] * base + np.sin(angles)[:, None] * other
        sight = centre - camera_m
        sight /= np.linalg.norm(sight)
        score = approaches @ sight - 10.0 * (approaches @ up > 1e-9)
        approach = approaches[int(np.argmax(score))]
        if approach @ up > 1e-9:
            continue
        rotation = np.column_stack([closing, np.cross(approach, closing), approach])
        centres.append(centre)
        chosen.append(_grasp(centre - hand.grasp_depth_m * approach, rotation, "antipodal", len(chosen) + 1, None,
                             float(width[i])))
        if len(chosen) == k:
            break
    return chosen


def view_grasps(result: PredictionResult, cam2table: NDArray[np.float64], points_table_m: NDArray[np.float64],
                hand: HandProfile, *, k: int, methods: tuple[str, ...], rng: np.random.Generator,
                antipodal: AntipodalOptions = AntipodalOptions()) -> dict[str, list[SimGrasp]]:
    """Up to ``k`` grasps per method (table frame) for one prediction ``result`` made in the
    camera frame whose pose is ``cam2table``; ``points_table_m`` is the view's cloud."""
    grasps = result.grasps
    out: dict[str, list[SimGrasp]] = {}
    for method in methods:
        if method == "after":
            out[method] = _from_poses([r.pose for r in grasps.after[:k]], cam2table, method)
        elif method == "before":
            out[method] = _from_poses([r.pose for r in grasps.before[:k]], cam2table, method)
        elif method == "random":
            out[method] = _random(result, hand, cam2table, k, rng)
        elif method == "density_camera":
            out[method] = _density_camera(grasps.before[:k], hand, cam2table)
        elif method == "antipodal":
            out[method] = antipodal_grasps(points_table_m, cam2table[:3, 3], hand, k=k, rng=rng, options=antipodal)
        elif method == "after_centred":
            out[method] = _centred(grasps.after[:k], result, hand, cam2table)
        else:
            raise InputError(f"expected methods among {', '.join(METHODS)}, got {method!r}")
    return out
