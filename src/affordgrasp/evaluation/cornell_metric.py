"""Grasps against the Cornell grasping data set's labelled rectangles.

Two scores:

*Rectangle metric* (Jiang, Moseson and Saxena, ICRA 2011; used by Lenz, Lee and Saxena 2015):
a predicted rectangle is right when some labelled rectangle overlaps it with an
intersection over union of at least ``min_iou`` (25 %) and their closing directions differ by
at most ``max_angle_deg`` (30 degrees, directions taken modulo pi). Rectangles, their pixel
and angle conventions and their overlap are those of :mod:`affordgrasp.evaluation.rectangles`.

*Point metric* as the Ardón 2018 thesis (section 5.4) modifies it: a grasp is right when its
centre lies within ``tolerance_m`` (10 mm) of the centre of some labelled rectangle, the
rectangle centres taken into 3-D through the image's point cloud (:func:`rectangle_centres_m`).

Camera: the data set publishes no intrinsics, and its clouds are not in the camera's frame,
but every cloud point carries the pixel it was seen at (the ``index`` field). A pinhole camera
(intrinsics and the pose of the cloud frame) is therefore fitted to each cloud
(:func:`fit_camera`): the direct linear transform on normalised coordinates (Hartley and
Zisserman, *Multiple View Geometry*, 2nd ed., sec. 7.1), split into intrinsics and pose by an
RQ decomposition, then refined by minimising the reprojection error without skew.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp.datasets.cornell import IMAGE_SHAPE_PX, index_to_row_col
from affordgrasp.errors import DegenerateCloudError, FitError, InputError
from affordgrasp.evaluation.rectangles import GraspRectangle, angle_difference_rad, rectangle_iou
from affordgrasp.geometry.camera import CameraIntrinsics, transform_points

if TYPE_CHECKING:
    from affordgrasp.io.clouds import Cloud

__all__ = [
    "CornellMetricOptions",
    "DEFAULT_OPTIONS",
    "PinholeCamera",
    "fit_camera",
    "nearest_distance_m",
    "organised_points",
    "point_match",
    "project_grasp",
    "rectangle_centres_m",
    "rectangle_match",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class CornellMetricOptions:
    """Thresholds of the metrics and of the camera fit.

    Attributes
    ----------
    min_iou
        Rectangle metric: least intersection over union with a labelled rectangle (Jiang et
        al. 2011: 25 %).
    max_angle_deg
        Rectangle metric: largest difference of closing directions, degrees (30).
    tolerance_m
        Point metric: largest distance from a labelled rectangle's centre, metres (Ardón 2018
        thesis, 5.4: 10 mm).
    jaw_m
        Length of a gripper plate, metres, drawn as the rectangle's ``height_px`` by
        :func:`project_grasp` (about a parallel-jaw finger pad).
    max_centre_distance_px
        :func:`rectangle_centres_m` takes the cloud point of the valid pixel nearest to a
        rectangle's centre, if it is at most this far (pixels); else the centre is unknown.
    max_fit_points
        :func:`fit_camera` fits on at most this many points, evenly spaced through the cloud.
    min_spread_ratio
        :func:`fit_camera` refuses clouds whose smallest principal spread is below this
        fraction of the largest (coplanar points do not determine a camera).
    max_rms_px
        :func:`fit_camera` fails when the fitted camera's root-mean-square reprojection error
        over the cloud exceeds this (pixels): the cloud is then no pinhole image of its pixels.
    """

    min_iou: float = 0.25
    max_angle_deg: float = 30.0
    tolerance_m: float = 0.010
    jaw_m: float = 0.02
    max_centre_distance_px: float = 10.0
    max_fit_points: int = 20_000
    min_spread_ratio: float = 1e-3
    max_rms_px: float = 1.5


DEFAULT_OPTIONS = CornellMetricOptions()
_MIN_FIT_POINTS = 6  # the projection matrix has 11 degrees of freedom, two equations per point


# ---------------------------------------------------------------------------- rectangle metric

def rectangle_match(pred: GraspRectangle, truths: Sequence[GraspRectangle], *,
                    min_iou: float = DEFAULT_OPTIONS.min_iou,
                    max_angle_deg: float = DEFAULT_OPTIONS.max_angle_deg) -> bool:
    """The rectangle metric: does some labelled rectangle agree with ``pred`` in closing
    direction (within ``max_angle_deg``, modulo 180 degrees) and overlap it by ``min_iou``?"""
    max_angle = math.radians(max_angle_deg)
    return any(angle_difference_rad(pred.angle_rad, t.angle_rad) <= max_angle and rectangle_iou(pred, t) >= min_iou
               for t in truths)


# -------------------------------------------------------------------------------- point metric

def nearest_distance_m(pred_centre_m: ArrayLike, truth_centres_m: ArrayLike) -> float | None:
    """Distance from the grasp centre (3,) to the nearest labelled rectangle's centre ((n, 3),
    same frame, metres; NaN rows, centres without a cloud point, are skipped), None when no
    centre is known."""
    pred = np.asarray(pred_centre_m, dtype=np.float64)
    truths = np.asarray(truth_centres_m, dtype=np.float64)
    if pred.shape != (3,) or not np.all(np.isfinite(pred)):
        raise InputError(f"expected the grasp centre as 3 finite numbers (metres), got {pred_centre_m!r}")
    if truths.size == 0:
        return None
    if truths.ndim != 2 or truths.shape[1] != 3:
        raise InputError(f"expected labelled centres as an (n, 3) array, got shape {truths.shape}")
    known = truths[np.all(np.isfinite(truths), axis=1)]
    return float(np.min(np.linalg.norm(known - pred, axis=1))) if len(known) else None


def point_match(pred_centre_m: ArrayLike, truth_centres_m: ArrayLike, *,
                tolerance_m: float = DEFAULT_OPTIONS.tolerance_m) -> bool:
    """The thesis's point metric: is the grasp centre (3,) within ``tolerance_m`` of some
    labelled rectangle's centre (see :func:`nearest_distance_m`)?"""
    distance = nearest_distance_m(pred_centre_m, truth_centres_m)
    return distance is not None and distance <= tolerance_m


def organised_points(cloud: Cloud) -> NDArray[np.float64]:
    """(480, 640, 3) float, metres: the cloud point seen at each pixel (``index`` field),
    NaN where the cloud has none."""
    if "index" not in cloud.fields:
        raise InputError(f"expected a Cornell cloud with an 'index' field, got fields {sorted(cloud.fields)}")
    finite = np.all(np.isfinite(cloud.points_m), axis=1)
    rows, cols = index_to_row_col(cloud.fields["index"][finite])
    grid = np.full((*IMAGE_SHAPE_PX, 3), np.nan)
    grid[rows, cols] = cloud.points_m[finite]
    return grid


def rectangle_centres_m(rectangles: Sequence[GraspRectangle], points_hw_m: ArrayLike, *,
                        max_distance_px: float = DEFAULT_OPTIONS.max_centre_distance_px) -> NDArray[np.float64]:
    """(n, 3) float, metres: each rectangle's centre in 3-D, the point of the valid pixel
    nearest to it in ``points_hw_m`` ((H, W, 3), NaN where no point, e.g. from
    :func:`organised_points`); a NaN row when no valid pixel is within ``max_distance_px``."""
    from scipy.spatial import cKDTree

    grid = np.asarray(points_hw_m, dtype=np.float64)
    if grid.ndim != 3 or grid.shape[2] != 3:
        raise InputError(f"expected points organised as (H, W, 3), got shape {grid.shape}")
    rows, cols = np.nonzero(np.all(np.isfinite(grid), axis=2))
    if not len(rows):
        raise DegenerateCloudError("expected at least one pixel with a 3-D point, got none")
    out = np.full((len(rectangles), 3), np.nan)
    if not len(rectangles):
        return out
    centres = np.array([r.centre_px for r in rectangles])
    distance, nearest = cKDTree(np.column_stack([cols, rows])).query(centres)
    close = distance <= max_distance_px
    out[close] = grid[rows[nearest[close]], cols[nearest[close]]]
    return out


# ------------------------------------------------------------------------------------- camera

@dataclass(frozen=True, eq=False)
class PinholeCamera:
    """A pinhole camera looking at a cloud.

    Attributes
    ----------
    intrinsics
        Focal lengths and principal point, pixels (OpenCV convention, no skew, no distortion).
    cloud2cam
        (4, 4) float: rigid transform from the cloud's frame to the camera's (OpenCV: x right,
        y down, z forward), ``p_cam = cloud2cam[:3, :3] @ p_cloud + cloud2cam[:3, 3]``,
        translation in metres.
    """

    intrinsics: CameraIntrinsics
    cloud2cam: NDArray[np.float64]

    def __post_init__(self) -> None:
        pose = np.array(self.cloud2cam, dtype=np.float64)
        if pose.shape != (4, 4):
            raise InputError(f"expected cloud2cam as a (4, 4) transform, got shape {pose.shape}")
        pose.setflags(write=False)
        object.__setattr__(self, "cloud2cam", pose)

    def to_camera(self, points_m: ArrayLike) -> NDArray[np.float64]:
        """(n, 3) points of the cloud frame in the camera frame, metres."""
        return transform_points(self.cloud2cam, np.asarray(points_m, dtype=np.float64).reshape(-1, 3))

    def project(self, points_m: ArrayLike) -> NDArray[np.float64]:
        """(n, 2) pixels (x, y) of (n, 3) cloud-frame points; all must be in front of the camera."""
        camera = self.to_camera(points_m)
        if np.any(camera[:, 2] <= 0.0):
            raise InputError(f"expected points in front of the camera, got {int(np.sum(camera[:, 2] <= 0.0))} "
                             "at or behind it")
        k = self.intrinsics
        return _pinhole(camera, k.fx, k.fy, k.cx, k.cy)


def _pinhole(camera_m: NDArray[np.float64], fx: float, fy: float, cx: float, cy: float) -> NDArray[np.float64]:
    """(n, 2) pixels (x, y) of (n, 3) camera-frame points in front of the camera."""
    return np.column_stack([fx * camera_m[:, 0] / camera_m[:, 2] + cx, fy * camera_m[:, 1] / camera_m[:, 2] + cy])


def _normalising(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Similarity moving ``points`` (n, d) to zero mean and mean distance sqrt(d)."""
    d = points.shape[1]
    mean = points.mean(axis=0)
    scale = math.sqrt(d) / float(np.mean(np.linalg.norm(points - mean, axis=1)))
    transform = np.eye(d + 1)
    transform[:d, :d] *= scale
    transform[:d, d] = -scale * mean
    return transform


def _dlt(points_m: NDArray[np.float64], pixels: NDArray[np.float64]) -> NDArray[np.float64]:
    """(3, 4) projection matrix, least squares on normalised coordinates, up to scale."""
    t3, t2 = _normalising(points_m), _normalising(pixels)
    x = np.column_stack([points_m, np.ones(len(points_m))]) @ t3.T
    uv = np.column_stack([pixels, np.ones(len(pixels))]) @ t2.T
    zeros = np.zeros_like(x)
    design = np.concatenate([np.hstack([x, zeros, -uv[:, :1] * x]), np.hstack([zeros, x, -uv[:, 1:2] * x])])
    normalised = np.linalg.svd(design, full_matrices=False)[2][-1].reshape(3, 4)
    return np.linalg.solve(t2, normalised @ t3)


def _decompose(projection: NDArray[np.float64], points_m: NDArray[np.float64]
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """K (skew kept), R, t of ``projection`` = K [R | t], signed so the points have positive depth."""
    from scipy.linalg import rq

    depth = projection[2, :3] @ points_m.T + projection[2, 3]
    if np.median(depth) < 0.0:
        projection = -projection
    k, r = rq(projection[:, :3])
    signs = np.diag(np.sign(np.diag(k)))
    k, r = k @ signs, signs @ r
    if np.linalg.det(r) < 0.0:
        raise FitError("expected pixels that a camera could see, got a mirror image of the cloud "
                       "(its pixel indices are flipped)")
    t = np.linalg.solve(k, projection[:, 3])
    return k / k[2, 2], r, t


def fit_camera(cloud: Cloud, *, options: CornellMetricOptions = DEFAULT_OPTIONS) -> PinholeCamera:
    """The pinhole camera that sees each cloud point at its pixel (``index`` field).

    ``cloud`` is a Cornell cloud as :meth:`affordgrasp.datasets.cornell.CornellSample.load_cloud`
    reads it (metres, any frame). A point back-projected from its pixel's depth reprojects
    onto it exactly; a point merely rounded to the pixel grid adds about 0.4 px root mean
    square to the residual.

    Raises
    ------
    InputError
        The cloud has no ``index`` field.
    DegenerateCloudError
        Fewer than 6 finite points, or points (nearly) on one plane.
    FitError
        The points are a mirror image of their pixels, or no pinhole camera reprojects them
        within ``options.max_rms_px``.
    """
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    if "index" not in cloud.fields:
        raise InputError(f"expected a Cornell cloud with an 'index' field, got fields {sorted(cloud.fields)}")
    finite = np.all(np.isfinite(cloud.points_m), axis=1)
    points = cloud.points_m[finite]
    if len(points) < _MIN_FIT_POINTS:
        raise DegenerateCloudError(f"expected at least {_MIN_FIT_POINTS} finite points to fit a camera, "
                                   f"got {len(points)}")
    rows, cols = index_to_row_col(cloud.fields["index"][finite])
    pixels = np.column_stack([cols, rows]).astype(np.float64)
    spread = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    if spread[-1] < options.min_spread_ratio * spread[0]:
        raise DegenerateCloudError(f"expected points off a single plane to fit a camera, got a spread ratio "
                                   f"{spread[-1] / spread[0]:.2e} (< {options.min_spread_ratio:g})")
    take = np.unique(np.linspace(0, len(points) - 1, min(len(points), options.max_fit_points)).round().astype(int))
    fit_points, fit_pixels = points[take], pixels[take]
    k, r, t = _decompose(_dlt(fit_points, fit_pixels), fit_points)

    def residuals(params: NDArray[np.float64]) -> NDArray[np.float64]:
        fx, fy, cx, cy = params[:4]
        camera = fit_points @ Rotation.from_rotvec(params[4:7]).as_matrix().T + params[7:]
        return (_pinhole(camera, fx, fy, cx, cy) - fit_pixels).ravel()

    start = np.concatenate([[k[0, 0], k[1, 1], k[0, 2], k[1, 2]], Rotation.from_matrix(r).as_rotvec(), t])
    solution = least_squares(residuals, start, x_scale="jac", method="lm").x
    if not np.all(solution[:2] > 0.0):
        raise FitError(f"expected positive focal lengths from the camera fit, got fx={solution[0]:.4g}, "
                       f"fy={solution[1]:.4g}: the cloud is no pinhole image of its pixels")
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec(solution[4:7]).as_matrix()
    pose[:3, 3] = solution[7:]
    camera = PinholeCamera(CameraIntrinsics(IMAGE_SHAPE_PX[1], IMAGE_SHAPE_PX[0], *map(float, solution[:4])), pose)
    in_camera = camera.to_camera(points)
    depth = in_camera[:, 2]
    if np.any(depth <= 0.0):
        raise FitError(f"expected every point in front of the fitted camera, got {int(np.sum(depth <= 0.0))} behind it")
    k = camera.intrinsics
    rms = float(np.sqrt(np.mean(np.sum((_pinhole(in_camera, k.fx, k.fy, k.cx, k.cy) - pixels) ** 2, axis=1))))
    logger.info("fitted camera fx=%.2f fy=%.2f cx=%.2f cy=%.2f (rms %.3f px over %d points)",
                *solution[:4], rms, len(points))
    if rms > options.max_rms_px:
        raise FitError(f"expected a pinhole camera reprojecting the cloud within {options.max_rms_px:g} px "
                       f"root mean square, got {rms:.2f} px")
    return camera


def project_grasp(position_m: ArrayLike, closing_axis: ArrayLike, width_m: float, camera: PinholeCamera, *,
                  jaw_m: float = DEFAULT_OPTIONS.jaw_m) -> GraspRectangle:
    """The rectangle a grasp draws in the image.

    Parameters
    ----------
    position_m
        (3,) the point between the fingers, cloud frame, metres (for a
        :class:`~affordgrasp.geometry.poses.GraspPose`, its ``grasp_point_m``, not the palm).
    closing_axis
        (3,) direction the fingers close along, cloud frame (normalised here).
    width_m
        Opening between the fingers, metres.
    camera
        The image's camera (:func:`fit_camera`).
    jaw_m
        Plate length, metres: drawn as ``height_px``, perpendicular to the closing direction in
        the image, at the depth of ``position_m``.

    The opening is the projection of the segment ``position_m +- width_m / 2 * closing_axis``;
    a closing axis along the line of sight draws no opening and raises :class:`InputError`.
    """
    position = np.asarray(position_m, dtype=np.float64)
    axis = np.asarray(closing_axis, dtype=np.float64)
    if position.shape != (3,) or axis.shape != (3,) or not (np.all(np.isfinite(position)) and np.all(np.isfinite(axis))):
        raise InputError(f"expected position_m and closing_axis as 3 finite numbers each, got shapes "
                         f"{position.shape} and {axis.shape}")
    norm = float(np.linalg.norm(axis))
    if norm == 0.0:
        raise InputError("expected a non-zero closing axis, got (0, 0, 0)")
    if not (width_m > 0 and jaw_m > 0):
        raise InputError(f"expected positive width_m and jaw_m, got {width_m} and {jaw_m}")
    half = 0.5 * width_m * axis / norm
    centre, first, second = camera.project(np.stack([position, position - half, position + half]))
    opening = second - first
    width_px = float(np.hypot(*opening))
    if width_px == 0.0:
        raise InputError("expected a closing axis that is not along the line of sight, got one that is")
    plate = np.array([-opening[1], opening[0]]) / width_px
    k = camera.intrinsics
    depth = float(camera.to_camera(position)[0, 2])
    # pixels per metre along the image direction ``plate`` for a segment parallel to the image plane
    height_px = jaw_m / (depth * math.hypot(plate[0] / k.fx, plate[1] / k.fy))
    return GraspRectangle(centre, math.atan2(opening[1], opening[0]), width_px, height_px)
