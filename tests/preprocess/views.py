"""Synthetic single views of simple objects, ray-cast as a depth camera sees them.

A box, an upright cylinder, a sphere or a tray (a floor ringed by low walls) stands on a large
table; a pinhole camera (Kinect v1 focal length, 525 px) looks at the object from
``elevation_deg`` above the table. One ray per pixel of a crop around the object's image (its
bounding box plus ``margin_px``, like a crop around a segmented object) returns the first
surface it meets, so faces turned away, the tray's floor behind its walls and the table hidden
behind the object are not seen. Depth noise follows the axial model of a Kinect (Nguyen, Izadi
and Lovell, 3DIMPVT 2012: sigma_z = 1.2 mm + 1.9 mm/m^2 (z - 0.4 m)^2) along each ray.

:meth:`View.object_only` is the same view with the table's pixels masked out, as a segmentation
front-end gives it. For the box, the cylinder and the tray, the largest plane in it is a face of
the object (the box's top, the cylinder's cap, the tray's floor).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

SHAPES = ("box", "cylinder", "sphere", "tray")
FOCAL_PX = 525.0
TABLE_HALF_M = 3.0


@dataclass(frozen=True, eq=False)
class View:
    points_m: NDArray[np.float64]  # (n, 3) sensor frame, metres (x right, y down, z forward)
    on_object: NDArray[np.bool_]  # (n,) the object's pixels (the rest is the table)
    normal: NDArray[np.float64]  # the true table normal, towards the camera
    offset_m: float  # normal . p + offset_m = 0 on the table
    contact_m: NDArray[np.float64]  # (3,) the object's centre on the table, sensor frame

    def object_only(self) -> NDArray[np.float64]:
        """(k, 3) the object's points alone."""
        return self.points_m[self.on_object]


def camera_pose(elevation_deg: float, azimuth_rad: float,
                distance_m: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The camera's position (3,) and axes (3, 3; rows right, down, forward) in the object
    frame, ``distance_m`` from the origin at ``elevation_deg`` above the table, looking at it."""
    elevation = np.radians(elevation_deg)
    camera = distance_m * np.array([np.cos(elevation) * np.cos(azimuth_rad),
                                    np.cos(elevation) * np.sin(azimuth_rad), np.sin(elevation)])
    forward = -camera / distance_m
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return camera, np.stack([right, np.cross(forward, right), forward])


def crop_rays(corners: NDArray[np.float64], camera: NDArray[np.float64], cam_axes: NDArray[np.float64],
              margin_px: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One ray per pixel of the crop around the image of ``corners`` (object frame) plus
    ``margin_px``: (n, 3) in the camera frame and in the object frame, unit depth along the
    optical axis."""
    in_cam = (corners - camera) @ cam_axes.T
    pixels = FOCAL_PX * in_cam[:, :2] / in_cam[:, 2:]
    low, high = np.floor(pixels.min(axis=0)) - margin_px, np.ceil(pixels.max(axis=0)) + margin_px
    u, v = np.meshgrid(np.arange(low[0], high[0] + 1), np.arange(low[1], high[1] + 1))
    rays_cam = np.column_stack([u.ravel() / FOCAL_PX, v.ravel() / FOCAL_PX, np.ones(u.size)])
    return rays_cam, rays_cam @ cam_axes


def _hit_rect(origin, rays, centre, axis_1, axis_2, half_1, half_2) -> NDArray[np.float64]:
    """(n,) ray parameter of the first hit with a rectangle (object frame), inf for none."""
    normal = np.cross(axis_1, axis_2)
    # A ray (nearly) parallel to the rectangle has t = +-inf or NaN: no hit, whatever the sums give.
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t = ((np.asarray(centre) - origin) @ normal) / (rays @ normal)
        at = origin + t[:, None] * rays - centre
        inside = (np.abs(at @ axis_1) <= half_1) & (np.abs(at @ axis_2) <= half_2) & (t > 0) & np.isfinite(t)
    return np.where(inside, t, np.inf)


def _hit_shape(shape: str, size_m: float, origin, rays) -> NDArray[np.float64]:
    """(n,) ray parameter of the first hit with the object, inf for none (object frame: z up,
    the object's centre on the table at the origin)."""
    x, y, z = np.eye(3)
    if shape in ("box", "tray"):
        hx, hy = size_m / 2, 0.35 * size_m
        if shape == "box":
            hz = 0.25 * size_m
            rects = [([0, 0, 2 * hz], x, y, hx, hy), ([hx, 0, hz], y, z, hy, hz), ([-hx, 0, hz], y, z, hy, hz),
                     ([0, hy, hz], x, z, hx, hz), ([0, -hy, hz], x, z, hx, hz)]
        else:
            h = 0.1 * size_m  # walls 0.2 size high, the floor's top 4 mm above the table
            rects = [([0, 0, 0.004], x, y, hx, hy), ([hx, 0, h], y, z, hy, h), ([-hx, 0, h], y, z, hy, h),
                     ([0, hy, h], x, z, hx, h), ([0, -hy, h], x, z, hx, h)]
        return np.min([_hit_rect(origin, rays, np.array(c, float), a1, a2, h1, h2) for c, a1, a2, h1, h2 in rects],
                      axis=0)
    radius = size_m / 2
    if shape == "sphere":
        centre = np.array([0.0, 0.0, radius])
        a = np.einsum("ij,ij->i", rays, rays)
        b = 2 * rays @ (origin - centre)
        c = (origin - centre) @ (origin - centre) - radius**2
        disc = b**2 - 4 * a * c
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
        return np.where((disc > 0) & (t > 0), t, np.inf)
    height = 0.4 * size_m
    a = rays[:, 0] ** 2 + rays[:, 1] ** 2
    b = 2 * (origin[0] * rays[:, 0] + origin[1] * rays[:, 1])
    c = origin[0] ** 2 + origin[1] ** 2 - radius**2
    disc = b**2 - 4 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
        t_cap = (height - origin[2]) / rays[:, 2]
    z_side = origin[2] + t_side * rays[:, 2]
    side = (disc > 0) & (t_side > 0) & (z_side >= 0) & (z_side <= height)
    at_cap = origin[:2] + t_cap[:, None] * rays[:, :2]
    cap = (t_cap > 0) & (np.hypot(at_cap[:, 0], at_cap[:, 1]) <= radius)
    return np.minimum(np.where(side, t_side, np.inf), np.where(cap, t_cap, np.inf))


def object_view(
    rng: np.random.Generator,
    *,
    shape: str = "box",
    elevation_deg: float = 45.0,
    azimuth_rad: float = 0.0,
    distance_m: float = 0.8,
    size_m: float = 0.12,
    margin_px: int = 8,
    depth_noise: bool = True,
) -> View:
    """One view of ``shape`` (largest side ``size_m``) from ``distance_m`` (to the object's
    centre on the table) at ``elevation_deg``, ``azimuth_rad`` about the table's normal.

    Box: size x 0.7 size x 0.5 size (its top the largest face); cylinder: diameter size, height
    0.4 size (its cap the largest face); sphere: diameter size; tray: size x 0.7 size, walls 0.2
    size high, floor 4 mm thick (its floor the largest face).
    """
    if shape not in SHAPES:
        raise ValueError(f"expected shape in {SHAPES}, got {shape!r}")
    camera, cam_axes = camera_pose(elevation_deg, azimuth_rad, distance_m)
    half = np.array([size_m / 2, 0.35 * size_m if shape in ("box", "tray") else size_m / 2, 0.0])
    top = {"box": 0.5, "tray": 0.2, "cylinder": 0.4, "sphere": 1.0}[shape] * size_m
    corners = np.array([[sx * half[0], sy * half[1], z] for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, top)])
    rays_cam, rays = crop_rays(corners, camera, cam_axes, margin_px)

    t_object = _hit_shape(shape, size_m, camera, rays)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = np.where(rays[:, 2] < 0, -camera[2] / rays[:, 2], np.inf)
    at_table = camera[:2] + t_table[:, None] * rays[:, :2]
    t_table[np.any(np.abs(at_table) > TABLE_HALF_M, axis=1)] = np.inf
    depth = np.minimum(t_object, t_table)  # t is the depth along the optical axis
    seen = np.isfinite(depth)
    depth, on_object = depth[seen], (t_object <= t_table)[seen]
    if depth_noise:
        depth = depth + rng.normal(size=len(depth)) * (0.0012 + 0.0019 * (depth - 0.4) ** 2)
    points = rays_cam[seen] * depth[:, None]
    normal = cam_axes @ np.array([0.0, 0.0, 1.0])
    contact = -cam_axes @ camera
    return View(points, on_object, normal, float(-normal @ contact), contact)
