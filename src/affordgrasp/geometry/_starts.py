"""What the fitter knows before any model exists: the starting states and the free space.

The starts are the combinations of which principal axis of the cloud is the superquadric's z,
a twist about it, and round and square exponents; with a viewpoint the visible points are one
side of the object, so the centre is pushed behind them. Points in sparse neighbourhoods
(outliers scatter through the volume, surface points crowd on a sheet) are kept out of them.

Free-space points are where the object cannot be: just in front of observed points (towards
the camera), beside the observed silhouette (the camera saw past the object there), outside
the convex hull of a complete cloud, and below the support plane (nothing lies under the
table).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError, cKDTree
from scipy.spatial.transform import Rotation

from affordgrasp.geometry._states import States
from affordgrasp.geometry.plane import SupportPlane

if TYPE_CHECKING:
    from affordgrasp.geometry.fitting import FitOptions

__all__ = ["dense_points", "free_space_points", "initial_states"]


def dense_points(points: NDArray[np.float64], opts: FitOptions) -> NDArray[np.bool_]:
    """(n,) bool: points whose k-th neighbour is not much farther than is typical."""
    k = min(opts.density_neighbours, points.shape[0] - 1)
    knn, _ = cKDTree(points).query(points, k=k + 1)
    kth = knn[:, -1]
    dense = kth <= opts.density_ratio * np.median(kth)
    return dense if dense.sum() >= opts.min_points else np.ones(points.shape[0], dtype=bool)


def initial_states(
    points: NDArray[np.float64], viewpoint: NDArray[np.float64] | None, extent: float, opts: FitOptions
) -> States:
    """Starts: each principal axis as z, twisted 0 or 45 degrees about it, round and boxy exponents.

    With a viewpoint the visible points are one side of the object, so the centre is pushed
    behind them and the axes are taken from the cloud completed by point symmetry about it.
    """
    centre = points.mean(axis=0)
    if viewpoint is not None:
        view = centre - viewpoint
        view /= np.linalg.norm(view)
        depth = (points - centre) @ view
        centre = centre + view * 0.5 * (depth.max() - depth.min())
        completed = np.concatenate([points, 2 * centre - points])
    else:
        completed = points
    centred = completed - centre
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    axes = vt.T  # columns: principal directions, largest spread first
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    twists = Rotation.from_euler("z", np.reshape(opts.twists_deg, (-1, 1)), degrees=True).as_matrix()
    rotations = []
    for z_col in range(3):
        x_col, y_col = [c for c in range(3) if c != z_col]
        base = axes[:, [x_col, y_col, z_col]]
        if np.linalg.det(base) < 0:
            base[:, 0] *= -1
        rotations.extend(base @ twists)
    rot = np.array(rotations)
    scales = np.maximum(np.percentile(np.abs(centred @ rot), 98, axis=1), 1e-3 * extent)
    n = rot.shape[0]
    exponent_starts = np.array(opts.exponent_starts, dtype=np.float64)
    reps = exponent_starts.shape[0]
    return States(
        scale=np.repeat(scales, reps, axis=0),
        exps=np.tile(exponent_starts, (n, 1)),
        t=np.tile(centre, (n * reps, 1)),
        rot=np.repeat(rot, reps, axis=0),
    )


def free_space_points(
    points: NDArray[np.float64],
    viewpoint: NDArray[np.float64] | None,
    plane: SupportPlane | None,
    extent: float,
    opts: FitOptions,
    *,
    front_of: NDArray[np.float64] | None = None,
    hull: bool = True,
) -> NDArray[np.float64]:
    """(m, 3) points known to be empty space, which the model must not contain.

    With a viewpoint: rays just beside the silhouette of ``points`` and, for ``front_of``,
    the space just in front of each point. Without one (and with ``hull``) the cloud is taken
    as complete, so nothing lies outside its convex hull; the hull of a subsample would cut
    corners off the object. With a support plane: just below the plane.
    """
    pieces = [np.empty((0, 3))]
    if viewpoint is not None:
        pieces.append(_silhouette_points(points, viewpoint, opts.silhouette_offset * extent, opts))
        if front_of is not None:
            rays = front_of - viewpoint
            rays /= np.linalg.norm(rays, axis=1, keepdims=True)
            pieces.append(front_of - opts.free_space_offset * extent * rays)
    elif hull:
        pieces.append(_beyond_hull_points(points, opts.silhouette_offset * extent))
    if plane is not None:
        below = points - (plane.signed_distance(points)[:, None] + opts.free_space_offset * extent) * plane.normal
        pieces.append(below)
    return np.concatenate(pieces)


def _beyond_hull_points(points: NDArray[np.float64], offset_m: float) -> NDArray[np.float64]:
    """Facet centres and vertices of the cloud's convex hull, pushed ``offset_m`` outwards."""
    try:
        hull = ConvexHull(points)
    except QhullError:
        return np.empty((0, 3))
    normals = hull.equations[:, :3]
    centres = points[hull.simplices].mean(axis=1) + offset_m * normals
    vertex_normals = np.zeros((points.shape[0], 3))
    np.add.at(vertex_normals, hull.simplices.ravel(), np.repeat(normals, 3, axis=0))
    vertex_normals = vertex_normals[hull.vertices]
    vertex_normals /= np.linalg.norm(vertex_normals, axis=1, keepdims=True)
    return np.concatenate([centres, points[hull.vertices] + offset_m * vertex_normals])


def _silhouette_points(
    points: NDArray[np.float64], viewpoint: NDArray[np.float64], offset_m: float, opts: FitOptions
) -> NDArray[np.float64]:
    """Points on rays just outside the silhouette, at depths spanning the object and beyond.

    The silhouette is the convex hull of the cloud's central projection, so the rays miss
    every observed point; had the object been there, the camera would have seen it.
    """
    centre = points.mean(axis=0)
    view = centre - viewpoint
    dist_c = float(np.linalg.norm(view))
    view /= dist_c
    least_aligned = np.eye(3)[int(np.argmin(np.abs(view)))]
    u = np.cross(view, least_aligned)
    u /= np.linalg.norm(u)
    v = np.cross(view, u)
    rel = points - viewpoint
    depth = rel @ view
    # Central projection onto the plane through the centroid, facing the camera.
    plane_xy = np.column_stack([rel @ u, rel @ v]) * (dist_c / depth)[:, None]
    try:
        hull = ConvexHull(plane_xy)
    except QhullError:
        return np.empty((0, 3))
    ring = _resample_closed(plane_xy[hull.vertices], opts.silhouette_points)
    outward = ring - plane_xy[hull.vertices].mean(axis=0)
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    ring = ring + offset_m * outward
    span = float(depth.max() - depth.min())
    depths = np.linspace(depth.min(), depth.max() + 2.0 * span, opts.silhouette_layers)
    # Ray through each ring point, scaled so that depth along ``view`` grows by 1 per unit.
    directions = (dist_c * view + ring[:, 0:1] * u + ring[:, 1:2] * v) / dist_c
    return (viewpoint + directions[None, :, :] * depths[:, None, None]).reshape(-1, 3)


def _resample_closed(polygon: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """``n`` points at equal arc length along a closed polygon (k, 2)."""
    closed = np.concatenate([polygon, polygon[:1]])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    at = np.linspace(0.0, arc[-1], n, endpoint=False)
    return np.column_stack([np.interp(at, arc, closed[:, 0]), np.interp(at, arc, closed[:, 1])])
