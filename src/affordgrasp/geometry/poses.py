"""A 6-D hand pose per grasp region (thesis 3.3), in the hand frame of :mod:`affordgrasp.geometry.hand`.

Placing the hand
----------------
The region centroid is projected radially onto the superquadric surface, giving the contact
point ``c``. The approach is the inward surface normal at ``c`` (analytic gradient of the
inside-outside function). The palm sits ``grasp_depth_m`` behind ``c``::

    position_m = c - grasp_depth_m * approach

and the hand superellipsoid H is centred on ``c``. The fingers reach
``finger_depth_m - grasp_depth_m`` beyond ``c``; they close across the object at the
*grasp point* ``g = c + t * approach``, with ``t`` the depth of the point of the approach
line nearest to the object's centre, limited to that reach. The closing axis is one of the
superquadric's three axes projected on the plane normal to the approach: the one with the
narrowest chord through ``g`` among those whose chord fits the hand's opening
``[min_opening_m, max_opening_m]``. ``width_m`` is that chord; ``feasible`` is False when
no axis fits.

Support plane
-------------
``support_plane`` is the surface the object rests on; its unit normal points from the
support towards the object ("up"), and only that normal matters here. The hand never comes
up through the support: ``approach . normal <= 0``. Where the inward normal points upwards
(the lower half of the object) the approach is tilted into the support plane; a region that
needs a tilt of more than ``PoseOptions.max_tilt_rad`` (the underside) is reported as not
feasible.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from affordgrasp._checks import as_points, as_unit_vector, as_vector
from affordgrasp.errors import InputError
from affordgrasp.geometry.hand import HandProfile
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.geometry.superquadric import Superquadric

__all__ = ["GraspPose", "PoseOptions", "hand_pose", "hand_poses", "hand_superquadric"]

logger = logging.getLogger(__name__)

_POSE_ARRAYS = ("position_m", "rotation", "quaternion_xyzw", "approach", "closing_axis", "grasp_point_m")


@dataclass(frozen=True, eq=False)
class GraspPose:
    """A 6-D hand pose for one grasp region, ready for a ``geometry_msgs/PoseStamped``.

    Attributes
    ----------
    position_m
        (3,) float, metres: the palm centre, in frame ``frame_id``.
    rotation
        (3, 3) float: hand axes (x closing, y, z approach) as columns, in ``frame_id``.
    quaternion_xyzw
        (4,) float: ``rotation`` as a unit quaternion, scalar last.
    frame_id
        Name of the frame the superquadric (and so the pose) is expressed in.
    approach
        (3,) unit vector: hand z, from the hand towards the object.
    closing_axis
        (3,) unit vector: hand x, the direction the fingers close along.
    width_m
        Object width the fingers must span along the closing axis, metres.
    feasible
        True when ``width_m`` fits the hand's opening and the approach did not have to be
        tilted by more than ``PoseOptions.max_tilt_rad`` to stay above the support.
    grasp_point_m
        (3,) float, metres: the point between the fingers at which ``width_m`` is measured.
    """

    position_m: NDArray[np.float64]
    rotation: NDArray[np.float64]
    quaternion_xyzw: NDArray[np.float64]
    frame_id: str
    approach: NDArray[np.float64]
    closing_axis: NDArray[np.float64]
    width_m: float
    feasible: bool
    grasp_point_m: NDArray[np.float64]

    def __post_init__(self) -> None:
        for name in _POSE_ARRAYS:
            getattr(self, name).setflags(write=False)

    def to_dict(self) -> dict[str, Any]:
        """The pose as JSON-ready values: frame, position (m), quaternion (x y z w), approach,
        closing axis, width (m) and whether the hand can close there."""
        return {
            "frame_id": self.frame_id,
            "position_m": self.position_m.tolist(),
            "quaternion_xyzw": self.quaternion_xyzw.tolist(),
            "approach": self.approach.tolist(),
            "closing_axis": self.closing_axis.tolist(),
            "width_m": self.width_m,
            "feasible": self.feasible,
        }


@dataclass(frozen=True)
class PoseOptions:
    """Numerical settings of :func:`hand_pose`.

    Attributes
    ----------
    support_tolerance
        ``approach . support_plane.normal`` above this (dimensionless cosine) counts as
        coming from below the support; such an approach is tilted into the support plane.
    max_tilt_rad
        A pose whose approach had to be tilted by more than this (radians) away from the
        inward normal is not feasible.
    min_axis_projection
        A superquadric axis whose projection on the plane normal to the approach is
        shorter than this (of a unit vector) is too close to the approach to close along.
    chord_samples
        Samples along a closing line used to bracket the object's chord (odd, so the grasp
        point itself is one of them).
    bisection_steps
        Bisection steps refining each end of a chord; 10 steps shrink a grid bracket of
        about a millimetre to about a micrometre, far below any hand's tolerance.
    """

    support_tolerance: float = 1e-9
    max_tilt_rad: float = float(np.deg2rad(30.0))
    min_axis_projection: float = 0.1
    chord_samples: int = 257
    bisection_steps: int = 10

    def __post_init__(self) -> None:
        samples = self.chord_samples
        if not (isinstance(samples, int) and samples >= 3 and samples % 2):
            raise InputError(f"expected chord_samples as an odd integer >= 3, got {samples!r}")
        if not (isinstance(self.bisection_steps, int) and self.bisection_steps >= 1):
            raise InputError(
                f"expected bisection_steps as a positive integer, got {self.bisection_steps!r}"
            )
        if not 0 < self.min_axis_projection < 1:
            raise InputError(f"expected min_axis_projection in (0, 1), got {self.min_axis_projection!r}")


def hand_pose(
    region_centroid_m: ArrayLike,
    superquadric: Superquadric,
    hand: HandProfile,
    *,
    frame_id: str = "cloud",
    support_plane: SupportPlane | None = None,
    options: PoseOptions = PoseOptions(),
) -> GraspPose:
    """The hand pose that grasps ``superquadric`` at one region (see the module docstring).

    Parameters
    ----------
    region_centroid_m
        (3,) float, metres, cloud frame: e.g. ``GraspRegion.centroid_m``.
    superquadric
        The object model, in the cloud frame named ``frame_id``.
    hand
        The end-effector, e.g. ``load_hand("icub")``.
    frame_id
        Name of the superquadric's cloud frame, copied into the pose.
    support_plane
        The surface the object rests on, cloud frame; None when it is not resting on
        anything known.

    Raises
    ------
    InputError
        The centroid is not 3 finite numbers or coincides with the superquadric's centre,
        or ``support_plane`` is neither a :class:`SupportPlane` nor None.
    """
    centroid = as_vector(region_centroid_m, "region_centroid_m", ravel=True).reshape(1, 3)
    return hand_poses(
        centroid, superquadric, hand, frame_id=frame_id, support_plane=support_plane, options=options
    )[0]


def hand_poses(
    region_centroids_m: ArrayLike,
    superquadric: Superquadric,
    hand: HandProfile,
    *,
    frame_id: str = "cloud",
    support_plane: SupportPlane | None = None,
    options: PoseOptions = PoseOptions(),
) -> tuple[GraspPose, ...]:
    """:func:`hand_pose` for (r, 3) centroids at once (vectorised), in the same order."""
    centroids = as_points(region_centroids_m, min_points=0, name="region_centroids_m", finite=True)
    if support_plane is not None and not isinstance(support_plane, SupportPlane):
        raise InputError(f"expected support_plane as a SupportPlane or None, got {type(support_plane).__name__}")
    if len(centroids) == 0:
        return ()
    centroids_obj = superquadric.obj_from_cloud(centroids)
    at_centre = np.linalg.norm(centroids_obj / superquadric.scale, axis=1) < 1e-9
    if at_centre.any():
        raise InputError(
            "expected region centroids away from the superquadric's centre, "
            f"got it at row {int(np.argmax(at_centre))}"
        )

    # Radial projection onto the surface, along the ray from the centre.
    shrink = 1.0 - superquadric.radial_distance(centroids) / np.linalg.norm(centroids_obj, axis=1)
    contacts = superquadric.cloud_from_obj(shrink[:, None] * centroids_obj)
    approach = -superquadric.normals(contacts)

    too_steep = np.zeros(len(centroids), dtype=bool)
    if support_plane is not None:
        up = as_unit_vector(support_plane.normal, "support_plane.normal")
        rising = approach @ up
        from_below = rising > options.support_tolerance
        too_steep = np.arcsin(np.clip(rising, -1.0, 1.0)) > options.max_tilt_rad
        approach[from_below] = _into_plane(approach[from_below], up, superquadric, contacts[from_below])

    axes = superquadric.rotation.T  # rows: the object's axes in the cloud frame
    along = approach @ axes.T  # (r, 3)
    projected = axes[None, :, :] - along[:, :, None] * approach[:, None, :]
    lengths = np.linalg.norm(projected, axis=2)
    usable = lengths > options.min_axis_projection
    directions = projected / np.where(usable, lengths, 1.0)[:, :, None]

    reach = hand.finger_depth_m - hand.grasp_depth_m
    depth = np.clip(np.einsum("ij,ij->i", superquadric.translation - contacts, approach), 0.0, reach)
    grasp_points = contacts + depth[:, None] * approach
    widths = _chord_lengths(
        superquadric, np.repeat(grasp_points, 3, axis=0), directions.reshape(-1, 3), options
    ).reshape(-1, 3)

    has_width = usable & (widths > 0)
    fits = has_width & (widths >= hand.min_opening_m) & (widths <= hand.max_opening_m)
    misfit = np.maximum(hand.min_opening_m - widths, 0) + np.maximum(widths - hand.max_opening_m, 0)
    choice = np.where(
        fits.any(axis=1),
        np.argmin(np.where(fits, widths, np.inf), axis=1),
        np.where(
            has_width.any(axis=1),
            np.argmin(np.where(has_width, misfit, np.inf), axis=1),
            np.argmax(lengths, axis=1),
        ),
    )
    rows = np.arange(len(centroids))
    closing = directions[rows, choice]
    rotations = np.stack([closing, np.cross(approach, closing), approach], axis=2)
    quaternions = Rotation.from_matrix(rotations).as_quat()
    positions = contacts - hand.grasp_depth_m * approach
    feasible = fits.any(axis=1) & ~too_steep
    logger.debug("%d hand poses, %d feasible", len(rows), int(feasible.sum()))
    return tuple(
        GraspPose(
            position_m=positions[i],
            rotation=rotations[i],
            quaternion_xyzw=quaternions[i],
            frame_id=frame_id,
            approach=approach[i],
            closing_axis=closing[i],
            width_m=float(widths[i, choice[i]]),
            feasible=bool(feasible[i]),
            grasp_point_m=grasp_points[i],
        )
        for i in rows
    )


def hand_superquadric(pose: GraspPose, hand: HandProfile) -> Superquadric:
    """The hand superellipsoid H placed at ``pose`` (centred on the contact point), for display."""
    return Superquadric(
        scale=hand.semi_axes_m,
        exponents=hand.exponents,
        rotation=pose.rotation,
        translation=pose.position_m + hand.grasp_depth_m * pose.approach,
    )


def _into_plane(
    approach: NDArray[np.float64],
    up: NDArray[np.float64],
    superquadric: Superquadric,
    contacts: NDArray[np.float64],
) -> NDArray[np.float64]:
    """(k, 3) approaches tilted into the support plane, still heading towards the object."""
    level = approach - np.outer(approach @ up, up)
    vertical = np.linalg.norm(level, axis=1) < 1e-9
    if vertical.any():  # straight up from below: the most level object axis, towards the centre
        axes = superquadric.rotation.T
        axis = axes[np.argmin(np.abs(axes @ up))]
        axis = axis - (axis @ up) * up
        towards = np.sign((superquadric.translation - contacts[vertical]) @ axis)
        level[vertical] = np.where(towards < 0, -1.0, 1.0)[:, None] * axis
    return level / np.linalg.norm(level, axis=1, keepdims=True)


def _chord_lengths(
    superquadric: Superquadric,
    points_m: NDArray[np.float64],
    directions: NDArray[np.float64],
    options: PoseOptions,
) -> NDArray[np.float64]:
    """(k,) metres: length of the superquadric's chord on each line ``point + t * direction``.

    The body is convex (exponents <= 2), so the inside of each line is one interval: it is
    bracketed on a regular grid of ``t`` and both ends are refined by bisection. A line
    that misses the body has length 0.
    """
    # The body lies inside the ball of radius |scale| about its centre.
    offset = np.linalg.norm(points_m - superquadric.translation, axis=1)
    bound = 1.01 * (offset + np.linalg.norm(superquadric.scale))
    t = bound[:, None] * np.linspace(-1.0, 1.0, options.chord_samples)  # (k, samples)

    def inside(tt: NDArray[np.float64]) -> NDArray[np.bool_]:
        points = points_m[:, None, :] + tt[..., None] * directions[:, None, :]
        return superquadric.contains(points.reshape(-1, 3)).reshape(tt.shape)

    on = inside(t)
    hit = on.any(axis=1)
    # Where hit, the grid ends are outside, so first >= 1 and last <= samples - 2.
    first = np.maximum(np.argmax(on, axis=1), 1)
    last = np.minimum(t.shape[1] - 1 - np.argmax(on[:, ::-1], axis=1), t.shape[1] - 2)
    rows = np.arange(t.shape[0])
    # Each end as a bracket [outer, inner]: outer outside the body, inner inside it.
    outer = np.stack([t[rows, first - 1], t[rows, last + 1]], axis=1)
    inner = np.stack([t[rows, first], t[rows, last]], axis=1)
    for _ in range(options.bisection_steps):
        mid = 0.5 * (outer + inner)
        mid_in = inside(mid)
        inner = np.where(mid_in, mid, inner)
        outer = np.where(mid_in, outer, mid)
    ends = 0.5 * (outer + inner)
    return np.where(hit, ends[:, 1] - ends[:, 0], 0.0)
