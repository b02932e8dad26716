"""A 6-D hand pose per grasp region (thesis 3.3), in the hand frame of :mod:`affordgrasp.geometry.hand`.

Placing the hand
----------------
The region centroid is projected radially onto the superquadric surface, giving the contact
point ``c``. The approach ``a`` is the inward surface normal at ``c`` (analytic gradient of the
inside-outside function). The closing axis is one of the superquadric's three axes projected
on the plane normal to the approach (below).

The tool centre point (TCP, the centre of H, between the finger pads) goes *into* the object
along the approach, to the grasp point ``g = c + t * a``; the palm sits ``grasp_depth_m``
behind it::

    position_m = g - grasp_depth_m * a

The thesis places H on the grasping area to show where the grasp is (3.3); a hand that closes
there, with its TCP on the surface, closes its fingers on a shallow slice of the object: the
Franka hand's pads reach 9 mm past its TCP, so on a can or a bottle they meet a chord of a
few centimetres at a steep angle and the object squeezes out between them. The fingers hold
when they close across the object's full width, so the depth ``t`` aims at the point of the
approach line nearest the object's centre (the superquadric's translation) -- half its extent
along the approach for a symmetric object -- and is then limited so that

* the palm stays clear of the object: the front face of the hand's body (``body_box_m``'s
  largest ``z``; the hand frame's origin for a profile without a body box) stays at least
  ``PoseOptions.palm_clearance_m`` short of every object point within the body's footprint
  (its ``x``-``y`` extent, plus ``collision_margin_m``); so the fingers close at most their
  free length ahead of the palm into the object;
* with a support plane, no corner of the hand's solid parts (only its palm and fingertip
  without boxes) comes closer to the support than ``support_clearance_m``;
* it is at least ``min_grip_m - (finger_depth_m - grasp_depth_m)``: where the palm or the
  support leave no room deeper (a flat object lying on the table, grasped from above), the
  TCP may stand off the surface, as long as the fingertips still reach ``min_grip_m`` past it.

``width_m`` is the object's chord along the closing axis through ``g``, or, where the TCP
stands off the surface, through the point halfway between the surface and the fingertips
(the middle of the part of the fingers that grips).

Feasibility
-----------
A pose is ``feasible`` when all of these hold:

* the opening fits: ``min_opening_m <= width_m`` and ``width_m + opening_clearance_m <=
  max_opening_m`` (the clearance covers the fit's error and the approach's aim);
* the hand's solid parts (``body_box_m`` and the two fingers of ``finger_box_m`` at the full
  opening, each grown by ``collision_margin_m``) hold no object point at the grasp pose nor
  anywhere on the straight approach from the pre-grasp pose ``pregrasp_m`` back along the
  approach (each box swept along ``-z``);
* with a support plane, the solid parts stay ``support_clearance_m`` above it along that
  approach;
* the approach did not have to be tilted by more than ``max_tilt_rad`` (below).

The object points are the caller's ``cloud_m`` (e.g. the grasp candidates: the model's
surface samples and the observed points on it), or the superquadric's surface sampled every
``model_spacing_m``. Of the three closing axes the pose takes the one with the narrowest
chord among those that are feasible; when none is, the narrowest that fits the opening; when
none fits, the one that misses the opening least.

Support plane
-------------
``support_plane`` is the surface the object rests on; its unit normal points from the
support towards the object ("up"). The hand never comes up through the support:
``approach . normal <= 0``. Where the inward normal points upwards (the lower half of the
object) the approach is tilted into the support plane; a region that needs a tilt of more
than ``PoseOptions.max_tilt_rad`` (the underside) is reported as not feasible. The plane's
offset limits the depth and the feasibility through the clearance above.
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
from affordgrasp.geometry._clearance import hand_clear, tcp_depths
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
        True when the hand can close there (module docstring): ``width_m`` fits the opening
        with its clearance, the hand's solid parts clear the object and the support from the
        pre-grasp pose to the grasp pose, and the approach was not tilted by more than
        ``PoseOptions.max_tilt_rad``.
    grasp_point_m
        (3,) float, metres: the TCP, ``position_m + grasp_depth_m * approach``, the point
        between the fingers at which ``width_m`` is measured.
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
    palm_clearance_m
        Gap kept between the front of the hand's body and the object, metres.
    opening_clearance_m
        Room beyond the object's width the open hand needs, metres (both sides together): the
        superquadric's width is off by a few millimetres on real clouds, and fingers that
        come down on the object's edge push it away instead of closing on it.
    support_clearance_m
        Least height of the hand's solid parts above the support plane, metres.
    collision_margin_m
        The hand's boxes grow by this on every side when checked against object points,
        metres: the model's surface samples are a few millimetres apart.
    pregrasp_m
        Distance back along the approach from which the open hand comes in, metres.
    model_spacing_m
        Spacing of the superquadric's surface samples used as the object's points when the
        caller gives none, metres.
    max_cloud_points
        Object points beyond this many are thinned to it (every k-th) for the checks.
    min_grip_m
        Least depth past the contact the fingertips must reach, metres (module docstring).
    """

    support_tolerance: float = 1e-9
    max_tilt_rad: float = float(np.deg2rad(30.0))
    min_axis_projection: float = 0.1
    chord_samples: int = 257
    bisection_steps: int = 10
    palm_clearance_m: float = 0.005
    opening_clearance_m: float = 0.005
    support_clearance_m: float = 0.003
    collision_margin_m: float = 0.002
    pregrasp_m: float = 0.10
    model_spacing_m: float = 0.004
    max_cloud_points: int = 4000
    min_grip_m: float = 0.004

    def __post_init__(self) -> None:
        for name in ("palm_clearance_m", "opening_clearance_m", "support_clearance_m", "collision_margin_m",
                     "pregrasp_m", "min_grip_m"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value >= 0):
                raise InputError(f"expected {name} as a non-negative number of metres, got {value!r}")
        if not (isinstance(self.model_spacing_m, int | float) and np.isfinite(self.model_spacing_m)
                and self.model_spacing_m > 0):
            raise InputError(f"expected model_spacing_m as a positive number of metres, got {self.model_spacing_m!r}")
        if not (isinstance(self.max_cloud_points, int) and self.max_cloud_points >= 1):
            raise InputError(f"expected max_cloud_points as a positive integer, got {self.max_cloud_points!r}")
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
    cloud_m: ArrayLike | None = None,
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
    cloud_m
        (n, 3) float, metres, cloud frame: the object's points the hand must not run into;
        None for the superquadric's surface samples.

    Raises
    ------
    InputError
        The centroid is not 3 finite numbers or coincides with the superquadric's centre,
        ``cloud_m`` is not (n, 3) finite numbers, or ``support_plane`` is neither a
        :class:`SupportPlane` nor None.
    """
    centroid = as_vector(region_centroid_m, "region_centroid_m", ravel=True).reshape(1, 3)
    return hand_poses(
        centroid, superquadric, hand, frame_id=frame_id, support_plane=support_plane, cloud_m=cloud_m,
        options=options,
    )[0]


def hand_poses(
    region_centroids_m: ArrayLike,
    superquadric: Superquadric,
    hand: HandProfile,
    *,
    frame_id: str = "cloud",
    support_plane: SupportPlane | None = None,
    cloud_m: ArrayLike | None = None,
    options: PoseOptions = PoseOptions(),
) -> tuple[GraspPose, ...]:
    """:func:`hand_pose` for (r, 3) centroids at once (vectorised), in the same order."""
    centroids = as_points(region_centroids_m, min_points=0, name="region_centroids_m", finite=True)
    if support_plane is not None and not isinstance(support_plane, SupportPlane):
        raise InputError(f"expected support_plane as a SupportPlane or None, got {type(support_plane).__name__}")
    cloud = None if cloud_m is None else as_points(cloud_m, min_points=0, name="cloud_m", finite=True)
    if len(centroids) == 0:
        return ()
    centroids_obj = superquadric.obj_from_cloud(centroids)
    at_centre = np.linalg.norm(centroids_obj / superquadric.scale, axis=1) < 1e-9
    if at_centre.any():
        raise InputError(
            "expected region centroids away from the superquadric's centre, "
            f"got it at row {int(np.argmax(at_centre))}"
        )
    if cloud is None or len(cloud) == 0:
        cloud = superquadric.sample_surface(options.model_spacing_m)
    if len(cloud) > options.max_cloud_points:
        cloud = cloud[:: -(-len(cloud) // options.max_cloud_points)]

    # Radial projection onto the surface, along the ray from the centre.
    shrink = 1.0 - superquadric.radial_distance(centroids) / np.linalg.norm(centroids_obj, axis=1)
    contacts = superquadric.cloud_from_obj(shrink[:, None] * centroids_obj)
    approach = -superquadric.normals(contacts)

    too_steep = np.zeros(len(centroids), dtype=bool)
    up = None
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
    directions = projected / np.where(usable, lengths, 1.0)[:, :, None]  # (r, 3 axes, 3)
    sides = np.cross(approach[:, None, :], directions)  # hand y of each choice

    # The cloud in the hand frame of each choice, less the depth: z measured from the contact.
    offsets = cloud[None, :, :] - contacts[:, None, :]  # (r, n, 3)
    local_x = np.einsum("rkc,rnc->rkn", directions, offsets)
    local_y = np.einsum("rkc,rnc->rkn", sides, offsets)
    local_z = np.einsum("rc,rnc->rn", approach, offsets)[:, None, :]
    depth = tcp_depths(superquadric, hand, contacts, approach, directions, sides, local_x, local_y, local_z,
                    support_plane, up, options)
    grasp_points = contacts[:, None, :] + depth[:, :, None] * approach[:, None, :]  # (r, 3, 3)
    reach = hand.finger_depth_m - hand.grasp_depth_m
    gripped = np.where(depth >= 0.0, depth, 0.5 * (depth + reach))
    widths = _chord_lengths(
        superquadric, (contacts[:, None, :] + gripped[:, :, None] * approach[:, None, :]).reshape(-1, 3),
        directions.reshape(-1, 3), options,
    ).reshape(-1, 3)

    has_width = usable & (widths > 0)
    fits = (has_width & (widths >= hand.min_opening_m)
            & (widths + options.opening_clearance_m <= hand.max_opening_m))
    clear = hand_clear(hand, depth, directions, sides, approach, contacts, local_x, local_y, local_z,
                   support_plane, up, options)
    good = fits & clear
    misfit = (np.maximum(hand.min_opening_m - widths, 0)
              + np.maximum(widths + options.opening_clearance_m - hand.max_opening_m, 0))
    choice = np.where(
        good.any(axis=1),
        np.argmin(np.where(good, widths, np.inf), axis=1),
        np.where(
            fits.any(axis=1),
            np.argmin(np.where(fits, widths, np.inf), axis=1),
            np.where(
                has_width.any(axis=1),
                np.argmin(np.where(has_width, misfit, np.inf), axis=1),
                np.argmax(lengths, axis=1),
            ),
        ),
    )
    rows = np.arange(len(centroids))
    closing = directions[rows, choice]
    tcps = grasp_points[rows, choice]
    rotations = np.stack([closing, np.cross(approach, closing), approach], axis=2)
    quaternions = Rotation.from_matrix(rotations).as_quat()
    positions = tcps - hand.grasp_depth_m * approach
    feasible = good[rows, choice] & ~too_steep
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
            grasp_point_m=tcps[i],
        )
        for i in rows
    )


def hand_superquadric(pose: GraspPose, hand: HandProfile) -> Superquadric:
    """The hand superellipsoid H placed at ``pose``, centred on its TCP (``pose.grasp_point_m``),
    for display."""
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
