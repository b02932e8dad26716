"""Synthetic single-view scenes for the pre-processing tests: a box or sphere on a tilted table.

The camera sits at the origin of the sensor frame looking along +z. Every scene records which
points belong to the table, the object and the outliers, and the true table plane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree


@dataclass(frozen=True, eq=False)
class Scene:
    points_m: NDArray[np.float64]  # (n, 3) sensor frame, metres
    label: NDArray[np.int8]  # (n,) TABLE, OBJECT or OUTLIER
    normal: NDArray[np.float64] | None  # true table normal, towards the camera
    offset_m: float | None  # normal . p + offset_m = 0 on the table
    top_face: NDArray[np.bool_]  # (n,) points on the box's top face (all False for a sphere)


TABLE, OBJECT, OUTLIER = 0, 1, 2


def _table_basis(tilt_rad: float, roll_rad: float) -> NDArray[np.float64]:
    """Rows u, v, n: table axes in the sensor frame, n tilted by tilt_rad from the line of sight."""
    normal = np.array([0.0, -np.sin(tilt_rad), -np.cos(tilt_rad)])
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    roll = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    normal = roll @ normal
    u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(normal, u), normal])


def _box_faces(
    centre: NDArray[np.float64], axes: NDArray[np.float64], half: NDArray[np.float64], density: float,
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Points on the camera-facing faces of a box (rows of `axes` are its axes; axis 2 is up)."""
    chunks, tops = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            face_centre = centre + sign * half[axis] * axes[axis]
            if axes[axis] @ (-face_centre) * sign <= 0:  # faces away from the camera at the origin
                continue
            others = [a for a in range(3) if a != axis]
            area = 4 * half[others[0]] * half[others[1]]
            count = max(1, int(density * area))
            st = rng.uniform(-1.0, 1.0, size=(count, 2)) * half[others]
            chunks.append(face_centre + st[:, :1] * axes[others[0]] + st[:, 1:] * axes[others[1]])
            tops.append(np.full(count, axis == 2 and sign > 0))
    return np.concatenate(chunks), np.concatenate(tops)


def object_on_table(
    rng: np.random.Generator,
    *,
    shape: str = "box",
    tilt_rad: float = np.radians(45.0),
    roll_rad: float = 0.3,
    distance_m: float = 0.8,
    size_m: float = 0.12,
    with_table: bool = True,
    table_half_m: float = 0.3,
    density_per_m2: float = 200_000.0,
    noise_m: float = 0.001,
    outlier_fraction: float = 0.01,
) -> Scene:
    """A box (size_m x 0.8 size_m x size_m) or sphere (diameter size_m) standing on a table."""
    u, v, n = _table_basis(tilt_rad, roll_rad)
    contact = np.array([0.0, 0.0, distance_m])
    if shape == "box":
        yaw = rng.uniform(0, np.pi)
        a = np.cos(yaw) * u + np.sin(yaw) * v
        b = np.cross(n, a)
        half = np.array([size_m / 2, 0.4 * size_m, size_m / 2])
        obj, top = _box_faces(contact + half[2] * n, np.stack([a, b, n]), half, density_per_m2, rng)
        footprint = max(half[0], half[1]) * np.sqrt(2)
    else:
        radius = size_m / 2
        centre = contact + radius * n
        count = int(density_per_m2 * 4 * np.pi * radius**2)
        directions = rng.normal(size=(count, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        obj = centre + radius * directions
        obj = obj[np.einsum("ij,ij->i", directions, -obj) > 0]  # the camera-facing half
        top = np.zeros(len(obj), dtype=bool)
        footprint = radius
    parts, labels, tops = [obj], [np.full(len(obj), OBJECT)], [top]
    if with_table:
        count = int(density_per_m2 * (2 * table_half_m) ** 2)
        st = rng.uniform(-table_half_m, table_half_m, size=(count, 2))
        st = st[np.hypot(st[:, 0], st[:, 1]) > footprint]  # hidden under the object
        table = contact + st[:, :1] * u + st[:, 1:] * v
        parts.append(table)
        labels.append(np.full(len(table), TABLE))
        tops.append(np.zeros(len(table), dtype=bool))
    points = np.concatenate(parts)
    points += rng.normal(scale=noise_m, size=points.shape)
    count = int(outlier_fraction * len(points))
    low, high = points.min(axis=0), points.max(axis=0)
    parts = [points, rng.uniform(low, high, size=(count, 3))]
    labels.append(np.full(count, OUTLIER))
    tops.append(np.zeros(count, dtype=bool))
    return Scene(
        points_m=np.concatenate(parts),
        label=np.concatenate(labels).astype(np.int8),
        normal=n if with_table else None,
        offset_m=float(-n @ contact) if with_table else None,
        top_face=np.concatenate(tops),
    )


def random_blob(rng: np.random.Generator, n: int, scale: float = 0.05) -> NDArray[np.float64]:
    """(n, 3) metres: a Gaussian blob of points 0.7 m in front of the camera, no table."""
    return rng.normal(scale=scale, size=(n, 3)) + [0.0, 0.0, 0.7]


def kept_mask(original: NDArray[np.float64], result: NDArray[np.float64]) -> NDArray[np.bool_]:
    """(n,) bool: which original points survive (without voxels, outputs are a subset)."""
    distance, index = cKDTree(original).query(result)
    assert distance.max(initial=0.0) == 0.0
    mask = np.zeros(len(original), dtype=bool)
    mask[index] = True
    return mask
