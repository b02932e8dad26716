"""A prediction as ROS messages: grasp poses and RViz markers, as plain dicts.

The dicts use the field names of the ROS message definitions, so a node of your own can fill
its messages from them without this package knowing rclpy or rospy:

* :func:`pose_stamped_dicts`: one ``geometry_msgs/PoseStamped`` per grasp region after the
  affordance constraint, best first;
* :func:`marker_array_dict`: one ``visualization_msgs/MarkerArray`` showing the fitted
  superquadric, each region's grasp candidates, each pose's approach and the hand at the best
  poses.

In ROS 2, ``rosidl_runtime_py.set_message_fields(PoseStamped(), d)`` fills a message from such
a dict. Every length is in metres and every pose is in the cloud's frame (``result.frame_id``
unless told otherwise); quaternions are ``x y z w``. Time stamps are given as integer
nanoseconds and split into ROS 2's ``sec`` and ``nanosec``; ROS 1's ``rospy.Time`` calls them
``secs`` and ``nsecs``, so a rospy node renames those two keys.

:func:`affordgrasp.ros.bags.write_result_bag` writes these dicts into ROS 1 and ROS 2 bags.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import InputError
from affordgrasp.geometry.hand import HandProfile, load_hand
from affordgrasp.geometry.poses import hand_superquadric
from affordgrasp.pipeline.result import PredictionResult

__all__ = ["MARKER_TYPES", "MarkerOptions", "marker_array_dict", "pose_stamped_dicts", "stamp_dict"]

#: ``visualization_msgs/Marker`` type and action constants used here.
MARKER_TYPES = MappingProxyType({"ARROW": 0, "SPHERE_LIST": 7, "TRIANGLE_LIST": 11, "ADD": 0, "DELETEALL": 3})

_NS_PER_S = 1_000_000_000
# Colors of the regions by rank (best first), cycled: distinct hues readable on RViz's grey.
_PALETTE = ((0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.4, 0.74),
            (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81))


@dataclass(frozen=True)
class MarkerOptions:
    """What :func:`marker_array_dict` draws, and how.

    Attributes
    ----------
    hands : int
        The hand superellipsoid is drawn at the poses of this many best regions.
    mesh_spacing_fraction : float
        Sample spacing of the superquadric and hand meshes over each one's largest semi-axis;
        coarser than :meth:`~affordgrasp.geometry.superquadric.Superquadric.to_mesh`'s default
        so a message stays a few thousand triangles.
    candidate_diameter_m : float
        Diameter of the spheres drawn at the grasp candidates, metres.
    arrow_length_m : float
        Length of the approach arrow, which ends at the palm centre, metres.
    arrow_shaft_m, arrow_head_m, arrow_head_length_m : float
        Arrow shaft diameter, head diameter and head length, metres.
    superquadric_rgba, hand_rgba : tuple of 4 floats
        Colors (red, green, blue, alpha in [0, 1]) of the superquadric and the hands.
    candidate_alpha : float
        Opacity of the candidate spheres and arrows (their color follows the rank).
    clear_previous : bool
        Start every array with a ``DELETEALL`` marker, so markers of an earlier message with
        more regions do not linger in RViz (turn off when several objects share the topic).
    """

    hands: int = 3
    mesh_spacing_fraction: float = 1 / 8
    candidate_diameter_m: float = 0.004
    arrow_length_m: float = 0.08
    arrow_shaft_m: float = 0.004
    arrow_head_m: float = 0.008
    arrow_head_length_m: float = 0.012
    superquadric_rgba: tuple[float, float, float, float] = (0.55, 0.65, 0.8, 0.5)
    hand_rgba: tuple[float, float, float, float] = (0.95, 0.6, 0.2, 0.6)
    candidate_alpha: float = 0.9
    clear_previous: bool = True

    def __post_init__(self) -> None:
        if self.hands < 0:
            raise InputError(f"expected hands >= 0, got {self.hands!r}")
        lengths = {name: getattr(self, name) for name in ("mesh_spacing_fraction", "candidate_diameter_m",
                                                          "arrow_length_m", "arrow_shaft_m", "arrow_head_m",
                                                          "arrow_head_length_m")}
        for name, value in lengths.items():
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"expected {name} as a positive number, got {value!r}")
        for name in ("superquadric_rgba", "hand_rgba"):
            rgba = np.asarray(getattr(self, name), dtype=np.float64)
            if rgba.shape != (4,) or not np.all((rgba >= 0) & (rgba <= 1)):
                raise InputError(f"expected {name} as 4 numbers in [0, 1], got {getattr(self, name)!r}")
        if not 0 <= self.candidate_alpha <= 1:
            raise InputError(f"expected candidate_alpha in [0, 1], got {self.candidate_alpha!r}")


def stamp_dict(stamp_ns: int) -> dict[str, int]:
    """``builtin_interfaces/Time`` of integer nanoseconds: ``{"sec", "nanosec"}``, nanosec in [0, 1e9)."""
    if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, (int, np.integer)):
        raise InputError(f"expected stamp_ns as integer nanoseconds, got {stamp_ns!r}")
    sec, nanosec = divmod(int(stamp_ns), _NS_PER_S)
    return {"sec": sec, "nanosec": nanosec}


def _header(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    return {"stamp": stamp_dict(stamp_ns), "frame_id": frame_id}


def _xyz(vector: NDArray[np.float64]) -> dict[str, float]:
    x, y, z = (float(v) for v in vector)
    return {"x": x, "y": y, "z": z}


def _points(points_m: NDArray[np.float64]) -> list[dict[str, float]]:
    return [{"x": x, "y": y, "z": z} for x, y, z in np.asarray(points_m, dtype=np.float64).tolist()]


def _rgba(rgb: Sequence[float], alpha: float) -> dict[str, float]:
    r, g, b = (float(v) for v in rgb)
    return {"r": r, "g": g, "b": b, "a": float(alpha)}


def pose_stamped_dicts(result: PredictionResult, *, stamp_ns: int, frame_id: str | None = None) -> list[dict[str, Any]]:
    """One ``geometry_msgs/PoseStamped`` per region after the affordance constraint, best first.

    Each is ``{"header": {"stamp": {"sec", "nanosec"}, "frame_id"}, "pose": {"position":
    {"x", "y", "z"}, "orientation": {"x", "y", "z", "w"}}}``: the palm centre in metres and the
    hand axes (x closing, z approach) as a unit quaternion. ``frame_id`` defaults to the
    result's frame, the one its poses are expressed in; give another name only for the same
    frame under a different name.
    """
    header = _header(stamp_ns, result.frame_id if frame_id is None else frame_id)
    out = []
    for ranked in result.grasps.after:
        x, y, z, w = (float(v) for v in ranked.pose.quaternion_xyzw)
        out.append({"header": header, "pose": {"position": _xyz(ranked.pose.position_m),
                                               "orientation": {"x": x, "y": y, "z": z, "w": w}}})
    return out


def _marker(header: dict[str, Any], namespace: str, marker_id: int, marker_type: str, *,
            scale: tuple[float, float, float], rgba: dict[str, float], points_m: NDArray[np.float64],
            action: str = "ADD") -> dict[str, Any]:
    return {
        "header": header,
        "ns": namespace,
        "id": marker_id,
        "type": MARKER_TYPES[marker_type],
        "action": MARKER_TYPES[action],
        # Lists and arrows given by their points are drawn in the header's frame as they are.
        "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
        "scale": dict(zip("xyz", (float(s) for s in scale))),
        "color": rgba,
        "lifetime": {"sec": 0, "nanosec": 0},
        "frame_locked": False,
        "points": _points(points_m),
    }


def _triangles(superquadric: Any, fraction: float) -> NDArray[np.float64]:
    """(3 m, 3) metres: the vertices of the mesh's m triangles, three by three."""
    mesh = superquadric.to_mesh(float(superquadric.scale.max()) * fraction)
    return np.asarray(mesh.vertices)[np.asarray(mesh.faces)].reshape(-1, 3)


def marker_array_dict(result: PredictionResult, *, stamp_ns: int, frame_id: str | None = None,
                      namespace: str = "affordgrasp", hand: HandProfile | str = "icub",
                      options: MarkerOptions = MarkerOptions()) -> dict[str, Any]:
    """A ``visualization_msgs/MarkerArray`` of one prediction: ``{"markers": [...]}``.

    In this order, all in namespace ``namespace`` with ids counting from 0:

    * a ``DELETEALL`` marker, when ``options.clear_previous``;
    * the fitted superquadric, a ``TRIANGLE_LIST`` (11);
    * per region after the affordance constraint, best first, in its rank's color: its grasp
      candidates as a ``SPHERE_LIST`` (7), and the pose's approach as an ``ARROW`` (0) given by
      two points, ending at the palm centre;
    * the hand superellipsoid (of ``hand``, the profile the prediction was made with) at the
      ``options.hands`` best poses, each a ``TRIANGLE_LIST``.

    Every marker has an identity pose (its points are in the header's frame), zero lifetime
    (it stays until replaced) and ``frame_locked`` False. ``frame_id`` defaults to the result's.
    """
    profile = hand if isinstance(hand, HandProfile) else load_hand(hand)
    header = _header(stamp_ns, result.frame_id if frame_id is None else frame_id)
    markers: list[dict[str, Any]] = []

    def add(marker_type: str, **fields: Any) -> None:
        markers.append(_marker(header, namespace, len(markers), marker_type, **fields))

    if options.clear_previous:
        add("ARROW", action="DELETEALL", scale=(0.0, 0.0, 0.0), rgba=_rgba((0, 0, 0), 0.0), points_m=np.empty((0, 3)))
    sq_rgba = options.superquadric_rgba
    add("TRIANGLE_LIST", scale=(1.0, 1.0, 1.0), rgba=_rgba(sq_rgba[:3], sq_rgba[3]),
        points_m=_triangles(result.fitted.superquadric, options.mesh_spacing_fraction))
    candidates = result.candidates.points_m
    diameter = options.candidate_diameter_m
    for rank, ranked in enumerate(result.grasps.after):
        color = _rgba(_PALETTE[rank % len(_PALETTE)], options.candidate_alpha)
        add("SPHERE_LIST", scale=(diameter, diameter, diameter), rgba=color,
            points_m=candidates[ranked.region.point_indices])
        tip = ranked.pose.position_m
        add("ARROW", scale=(options.arrow_shaft_m, options.arrow_head_m, options.arrow_head_length_m), rgba=color,
            points_m=np.stack([tip - options.arrow_length_m * ranked.pose.approach, tip]))
    hand_rgba = options.hand_rgba
    for ranked in result.grasps.after[:options.hands]:
        add("TRIANGLE_LIST", scale=(1.0, 1.0, 1.0), rgba=_rgba(hand_rgba[:3], hand_rgba[3]),
            points_m=_triangles(hand_superquadric(ranked.pose, profile), options.mesh_spacing_fraction))
    return {"markers": markers}
