"""Pinhole cameras: intrinsics, rigid transforms, projection and back-projection.

Conventions
-----------
- Camera frame: OpenCV (x right, y down, z forward along the optical axis). Metres.
- Poses are (4, 4) homogeneous transforms named ``<from>2<to>``: ``cam2table`` maps camera-frame
  points to the table frame, ``p_table = cam2table[:3, :3] @ p_cam + cam2table[:3, 3]``.
- Pixels: OpenCV, ``(u, v)`` is (column, row) and the centre of pixel ``(u, v)`` is at
  ``(u, v)``, so a pixel's ray is ``((u - cx) / fx, (v - cy) / fy, 1)``. No skew, no distortion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import InputError

__all__ = [
    "CameraIntrinsics",
    "backproject",
    "backproject_pixels",
    "look_at_cam2table",
    "pixel_rays",
    "project_points",
    "transform_points",
]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in the OpenCV convention (pixel centres at integer coordinates).

    Attributes
    ----------
    width, height
        Image size, pixels.
    fx, fy
        Focal lengths, pixels.
    cx, cy
        Principal point, pixels (OpenCV: the centre of the top-left pixel is (0, 0)).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise InputError(f"expected a positive image size, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise InputError(f"expected positive focal lengths, got fx={self.fx}, fy={self.fy}")

    @property
    def matrix(self) -> NDArray[np.float64]:
        """(3, 3) float: the camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def vertical_fov_rad(self) -> float:
        """Vertical field of view, radians (for a centred principal point)."""
        return float(2.0 * np.arctan(self.height / (2.0 * self.fy)))

    def scaled(self, factor: float) -> CameraIntrinsics:
        """The same camera at ``factor`` times the resolution (e.g. 0.5 for 320 x 240)."""
        width, height = round(self.width * factor), round(self.height * factor)
        sx, sy = width / self.width, height / self.height
        return CameraIntrinsics(width, height, self.fx * sx, self.fy * sy,
                                (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)

    def cropped(self, u0: int, v0: int, width: int, height: int) -> CameraIntrinsics:
        """Intrinsics of the ``width`` x ``height`` crop whose top-left pixel is ``(u0, v0)``."""
        return CameraIntrinsics(width, height, self.fx, self.fy, self.cx - u0, self.cy - v0)

    def to_dict(self) -> dict[str, float | int]:
        """``{width, height, fx, fy, cx, cy}``."""
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy}


def transform_points(pose: NDArray[np.floating], points: NDArray[np.floating]) -> NDArray[np.float64]:
    """Apply a (4, 4) homogeneous ``pose`` to (n, 3) ``points``; returns (n, 3) float."""
    pose = np.asarray(pose, dtype=np.float64)
    return np.asarray(points, dtype=np.float64) @ pose[:3, :3].T + pose[:3, 3]


def look_at_cam2table(target_table: NDArray[np.floating], distance_m: float, elevation_rad: float,
                      azimuth_rad: float) -> NDArray[np.float64]:
    """Pose of a camera on a sphere around ``target_table``, looking at it with no roll.

    Parameters
    ----------
    target_table
        (3,) float, metres, table frame (z up): the point the optical axis goes through.
    distance_m
        Camera-to-target distance, metres (> 0).
    elevation_rad
        Angle of the camera above the table plane, radians, in (0, pi/2).
    azimuth_rad
        Angle about the table's z axis from its x axis, radians.

    Returns
    -------
    (4, 4) float: ``cam2table``, OpenCV camera axes (x right, y down, z forward).
    """
    if not (distance_m > 0):
        raise InputError(f"expected a positive camera distance in metres, got {distance_m}")
    if not (0 < elevation_rad < np.pi / 2):
        raise InputError(f"expected an elevation in (0, pi/2) radians, got {elevation_rad}")
    target = np.asarray(target_table, dtype=np.float64).reshape(3)
    ce, se = np.cos(elevation_rad), np.sin(elevation_rad)
    eye = target + distance_m * np.array([ce * np.cos(azimuth_rad), ce * np.sin(azimuth_rad), se])
    forward = (target - eye) / distance_m
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    cam2table = np.eye(4)
    cam2table[:3, 0], cam2table[:3, 1], cam2table[:3, 2], cam2table[:3, 3] = right, down, forward, eye
    return cam2table


def project_points(points_cam: NDArray[np.floating], intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """(n, 2) float pixels ``(u, v)`` of (n, 3) camera-frame points, metres, in front of the camera.

    Raises
    ------
    InputError
        ``points_cam`` is not (n, 3), or a point is at or behind the camera (z <= 0).
    """
    points = np.asarray(points_cam, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"expected (n, 3) camera-frame points, got shape {points.shape}")
    if np.any(points[:, 2] <= 0.0):
        raise InputError(f"expected points in front of the camera, got {int(np.sum(points[:, 2] <= 0.0))} "
                         "at or behind it")
    uv = points[:, :2] / points[:, 2:3]
    return uv * [intrinsics.fx, intrinsics.fy] + [intrinsics.cx, intrinsics.cy]


def backproject_pixels(uv_px: NDArray[np.floating], depth_m: NDArray[np.floating],
                       intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """Camera-frame points of pixels ``uv_px`` seen at depths ``depth_m``: the inverse of
    :func:`project_points`.

    Parameters
    ----------
    uv_px
        (n, 2) float, pixels ``(u, v)``, OpenCV convention (need not be integers).
    depth_m
        (n,) float, metres along the optical axis (the points' z).

    Returns
    -------
    (n, 3) float, metres, camera frame.
    """
    uv = np.asarray(uv_px, dtype=np.float64)
    depth = np.asarray(depth_m, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2 or depth.shape != (len(uv),):
        raise InputError(f"expected (n, 2) pixels and (n,) depths, got shapes {uv.shape} and {depth.shape}")
    x = (uv[:, 0] - intrinsics.cx) / intrinsics.fx
    y = (uv[:, 1] - intrinsics.cy) / intrinsics.fy
    return np.column_stack([x * depth, y * depth, depth])


def pixel_rays(intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """(h, w, 3) float: the ray through each pixel centre scaled to unit depth (z = 1)."""
    u = (np.arange(intrinsics.width, dtype=np.float64) - intrinsics.cx) / intrinsics.fx
    v = (np.arange(intrinsics.height, dtype=np.float64) - intrinsics.cy) / intrinsics.fy
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv, np.ones_like(uu)], axis=-1)


def backproject(depth_m: NDArray[np.floating], mask: NDArray[np.bool_],
                intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """Points of the masked pixels of a depth image that have a depth reading.

    Parameters
    ----------
    depth_m
        (h, w) float, metres along the optical axis, 0 = no reading.
    mask
        (h, w) bool, the pixels to keep.
    intrinsics
        The image's intrinsics (OpenCV pixel centres).

    Returns
    -------
    (n, 3) float, metres, camera frame, in row-major pixel order.
    """
    depth = np.asarray(depth_m, dtype=np.float64)
    expected = (intrinsics.height, intrinsics.width)
    if depth.shape != expected or mask.shape != expected:
        raise InputError(f"expected depth and mask of shape {expected}, got {depth.shape} and {mask.shape}")
    keep = mask & (depth > 0)
    return pixel_rays(intrinsics)[keep] * depth[keep][:, None]
