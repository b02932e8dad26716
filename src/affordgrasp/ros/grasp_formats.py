"""A prediction's grasps in the formats robot stacks and grasp-learning tools take.

:func:`export_grasps` gives the grasp regions after the affordance constraint, best first, as

* ``json``: the prediction's own JSON (:meth:`~affordgrasp.pipeline.result.PredictionResult.to_dict`);
* ``moveit``: one ``moveit_msgs/Grasp`` per region, as a dict with the message's field names
  (see :mod:`affordgrasp.ros.messages` for how such dicts fill ROS messages);
* ``graspnet``: graspnetAPI's (GraspNet-1Billion) rows, an (N, 17) float array;
* ``transforms``: (N, 4, 4) hand-to-cloud transforms, ACRONYM's ``grasps/transforms`` form.

Frames
------
Every pose is in the cloud's frame (``result.frame_id``), metres, quaternions ``x y z w``.
Our hand frame (:mod:`affordgrasp.geometry.hand`) approaches along ``z`` and closes along
``x``, origin at the palm; the tool centre point (TCP) is ``grasp_depth_m`` ahead of the palm
and lies inside the object, on the approach line through the chosen region, where the
fingers close across it (:mod:`affordgrasp.geometry.poses`).

* ``moveit``: ``grasp_pose`` is the pose of the profile's ``parent_link`` (not of the
  fingertips): the hand pose times ``inv(hand.link_from_hand)``. ``pre_grasp_approach``
  moves along the profile's ``approach_axis`` and ``post_grasp_retreat`` (and
  ``post_place_retreat``) back along it, both stated in the ``parent_link`` frame.
  ``pre_grasp_posture`` opens the hand fully (``max_opening_m``); ``grasp_posture`` closes
  it to the grasp's width (clipped to the hand's range), through the profile's finger
  joints (:meth:`~affordgrasp.geometry.hand.HandProfile.joint_positions`); a profile with
  no finger joints gives empty postures.
* ``graspnet``: ``[score, width, height, depth, R (9, row-major), t (3), object_id]``. The
  graspnet gripper frame approaches along its ``x`` and closes along its ``y``, so
  ``R = R_hand @ GRASPNET_FROM_HAND`` (our z becomes its x, our x its y, our y its z);
  ``t`` is the TCP; ``width`` the object width across the fingers (m); ``height`` the
  hand's thickness across the closing plane (twice H's y semi-axis, m); ``depth`` how far
  the fingertips reach past the TCP (``finger_depth_m - grasp_depth_m``, m).
* ``transforms``: ``T = [[R_hand, palm], [0, 0, 0, 1]]``, ``p_cloud = T @ p_hand``: approach
  along +z, closing along x, as ACRONYM's grasp transforms (whose Franka gripper frame is
  the ROS ``panda_hand`` frame rotated -90 degrees about z, i.e. closing along x as ours).

:func:`hand_transforms_from` converts any of the four back to hand-to-cloud transforms, and
:func:`encode_grasps` gives the bytes of a file (``.npy`` for arrays, JSON otherwise).
"""

from __future__ import annotations

import enum
import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from affordgrasp.errors import InputError
from affordgrasp.geometry.hand import HandProfile, load_hand
from affordgrasp.pipeline.result import PredictionResult
from affordgrasp.ros.messages import stamp_dict

__all__ = ["GRASPNET_COLUMNS", "GRASPNET_FROM_HAND", "GraspExportOptions", "GraspFormat", "encode_grasps",
           "export_grasps", "hand_transforms_from", "tcp_points"]

#: The 17 columns of a graspnetAPI grasp row.
GRASPNET_COLUMNS = ("score", "width", "height", "depth", "r00", "r01", "r02", "r10", "r11", "r12", "r20", "r21",
                    "r22", "tx", "ty", "tz", "object_id")
#: (3, 3): graspnet's gripper axes (x approach, y closing, z = x cross y) as columns in our hand
#: frame; ``R_graspnet = R_hand @ GRASPNET_FROM_HAND``.
GRASPNET_FROM_HAND = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
GRASPNET_FROM_HAND.setflags(write=False)

_NS_PER_S = 1_000_000_000


class GraspFormat(str, enum.Enum):
    """The forms :func:`export_grasps` gives grasps in (see the module docstring)."""

    json = "json"
    moveit = "moveit"
    graspnet = "graspnet"
    transforms = "transforms"


@dataclass(frozen=True)
class GraspExportOptions:
    """Settings of :func:`export_grasps` that the prediction does not decide.

    Attributes
    ----------
    approach_desired_m, approach_min_m
        ``pre_grasp_approach``'s desired and minimum distances, metres: MoveIt plans the last
        stretch to the grasp as a straight move along the approach of this length.
    retreat_desired_m, retreat_min_m
        ``post_grasp_retreat``'s (and ``post_place_retreat``'s) desired and minimum distances,
        metres, back along the approach.
    posture_time_s
        ``time_from_start`` of the single point of each posture, seconds.
    max_contact_force_n
        ``max_contact_force``, newtons; 0 (or less) disables it, as MoveIt reads it.
    allowed_touch_objects
        Names of planning-scene objects the hand may touch while grasping (e.g. the object's
        own collision object).
    object_id
        The graspnet rows' object id (graspnetAPI indexes its own object list; -1 for none).
    feasible_only
        Leave out the poses the hand cannot close on (``GraspPose.feasible`` False); the
        ``json`` format always holds every region.
    """

    approach_desired_m: float = 0.10
    approach_min_m: float = 0.05
    retreat_desired_m: float = 0.10
    retreat_min_m: float = 0.05
    posture_time_s: float = 0.5
    max_contact_force_n: float = 0.0
    allowed_touch_objects: tuple[str, ...] = ()
    object_id: int = -1
    feasible_only: bool = False

    def __post_init__(self) -> None:
        for low, high in (("approach_min_m", "approach_desired_m"), ("retreat_min_m", "retreat_desired_m")):
            lo, hi = getattr(self, low), getattr(self, high)
            if not (_is_real(lo) and _is_real(hi) and 0 <= lo <= hi):
                raise InputError(f"expected 0 <= {low} <= {high} (metres), got {lo!r} and {hi!r}")
        if not (_is_real(self.posture_time_s) and self.posture_time_s >= 0):
            raise InputError(f"expected posture_time_s as a non-negative number of seconds, "
                             f"got {self.posture_time_s!r}")
        if not _is_real(self.max_contact_force_n):
            raise InputError(f"expected max_contact_force_n as a finite number of newtons, "
                             f"got {self.max_contact_force_n!r}")
        touch = self.allowed_touch_objects
        if isinstance(touch, str) or not all(isinstance(name, str) for name in touch):
            raise InputError(f"expected allowed_touch_objects as a tuple of names, got {touch!r}")
        object.__setattr__(self, "allowed_touch_objects", tuple(touch))
        if isinstance(self.object_id, bool) or not isinstance(self.object_id, int | np.integer):
            raise InputError(f"expected object_id as an integer, got {self.object_id!r}")


def _is_real(value: Any) -> bool:
    numeric = isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)
    return numeric and math.isfinite(value)


def _format(fmt: GraspFormat | str) -> GraspFormat:
    try:
        return GraspFormat(fmt)
    except ValueError:
        raise InputError(f"expected a grasp format among {', '.join(f.value for f in GraspFormat)}, "
                         f"got {fmt!r}") from None


def _profile(hand: HandProfile | str) -> HandProfile:
    return hand if isinstance(hand, HandProfile) else load_hand(hand)


def export_grasps(result: PredictionResult, fmt: GraspFormat | str, *, hand: HandProfile | str,
                  stamp_ns: int = 0, frame_id: str | None = None,
                  options: GraspExportOptions = GraspExportOptions()) -> Any:
    """The grasps of ``result`` (regions after the affordance constraint, best first) in ``fmt``.

    Parameters
    ----------
    result
        A prediction, e.g. of :meth:`~affordgrasp.pipeline.core.Pipeline.predict`.
    fmt
        A :class:`GraspFormat` or its name.
    hand
        The profile the prediction was made with (a :class:`HandProfile` or a profile name or
        file, as :func:`~affordgrasp.geometry.hand.load_hand` reads).
    stamp_ns
        ``moveit``: the headers' stamp, integer nanoseconds.
    frame_id
        ``moveit``: the grasp poses' frame name; defaults to the result's (the frame the poses
        are in; give another name only for the same frame).

    Returns
    -------
    ``json``: the prediction's JSON dict; ``moveit``: a list of ``moveit_msgs/Grasp`` dicts;
    ``graspnet``: an (N, 17) float64 array; ``transforms``: an (N, 4, 4) float64 array.

    Raises
    ------
    InputError
        Unknown format, bad ``hand``, ``stamp_ns`` or ``options``.
    """
    chosen = _format(fmt)
    if not isinstance(options, GraspExportOptions):
        raise InputError(f"expected options as GraspExportOptions, got {type(options).__name__}")
    profile = _profile(hand)
    if chosen is GraspFormat.json:
        return result.to_dict()
    ranked = [r for r in result.grasps.after if r.pose.feasible or not options.feasible_only]
    transforms = _hand_transforms(ranked)
    if chosen is GraspFormat.transforms:
        return transforms
    if chosen is GraspFormat.graspnet:
        return _graspnet_rows(ranked, transforms, profile, options)
    stamp = stamp_dict(stamp_ns)
    frame = result.frame_id if frame_id is None else frame_id
    if not isinstance(frame, str):
        raise InputError(f"expected frame_id as a string, got {frame!r}")
    links = transforms @ np.linalg.inv(profile.link_from_hand)
    return [_grasp_dict(f"{result.name}/{rank}", r, link, profile, stamp, frame, options)
            for rank, (r, link) in enumerate(zip(ranked, links), start=1)]


def _hand_transforms(ranked: Sequence[Any]) -> NDArray[np.float64]:
    transforms = np.tile(np.eye(4), (len(ranked), 1, 1))
    for k, r in enumerate(ranked):
        transforms[k, :3, :3] = r.pose.rotation
        transforms[k, :3, 3] = r.pose.position_m
    return transforms


def _graspnet_rows(ranked: Sequence[Any], transforms: NDArray[np.float64], hand: HandProfile,
                   options: GraspExportOptions) -> NDArray[np.float64]:
    rows = np.empty((len(ranked), 17))
    rows[:, 0] = [r.score for r in ranked]
    rows[:, 1] = [r.pose.width_m for r in ranked]
    rows[:, 2] = 2.0 * hand.semi_axes_m[1]
    rows[:, 3] = hand.finger_depth_m - hand.grasp_depth_m
    rows[:, 4:13] = (transforms[:, :3, :3] @ GRASPNET_FROM_HAND).reshape(-1, 9)
    rows[:, 13:16] = tcp_points(transforms, hand)
    rows[:, 16] = options.object_id
    return rows


def tcp_points(transforms: NDArray[np.float64], hand: HandProfile | str) -> NDArray[np.float64]:
    """(N, 3) metres: the TCP of (N, 4, 4) hand-to-cloud transforms, in the cloud frame."""
    transforms = np.asarray(transforms, dtype=np.float64)
    return transforms[:, :3, :3] @ _profile(hand).tcp_hand_m + transforms[:, :3, 3]


def _xyz(vector: NDArray[np.float64]) -> dict[str, float]:
    x, y, z = (float(v) for v in vector)
    return {"x": x, "y": y, "z": z}


def _pose(transform: NDArray[np.float64]) -> dict[str, Any]:
    x, y, z, w = Rotation.from_matrix(transform[:3, :3]).as_quat(canonical=True)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    return {"position": _xyz(transform[:3, 3]),
            "orientation": {"x": x / norm, "y": y / norm, "z": z / norm, "w": w / norm}}


def _duration(seconds: float) -> dict[str, int]:
    sec, nanosec = divmod(round(seconds * _NS_PER_S), _NS_PER_S)
    return {"sec": int(sec), "nanosec": int(nanosec)}


def _posture(hand: HandProfile, opening_m: float, stamp: dict[str, int], options: GraspExportOptions) -> dict[str, Any]:
    """A ``trajectory_msgs/JointTrajectory`` holding the finger joints at ``opening_m``."""
    points = [] if not hand.finger_joints else [{
        "positions": hand.joint_positions(opening_m).tolist(), "velocities": [], "accelerations": [], "effort": [],
        "time_from_start": _duration(options.posture_time_s)}]
    return {"header": {"stamp": stamp, "frame_id": ""}, "joint_names": list(hand.joint_names), "points": points}


def _translation(direction: NDArray[np.float64], frame: str, stamp: dict[str, int], desired_m: float,
                 min_m: float) -> dict[str, Any]:
    """A ``moveit_msgs/GripperTranslation`` along ``direction`` (unit, in ``frame``)."""
    return {"direction": {"header": {"stamp": stamp, "frame_id": frame}, "vector": _xyz(direction)},
            "desired_distance": float(desired_m), "min_distance": float(min_m)}


def _grasp_dict(grasp_id: str, ranked: Any, link: NDArray[np.float64], hand: HandProfile, stamp: dict[str, int],
                frame: str, options: GraspExportOptions) -> dict[str, Any]:
    approach = hand.approach_axis
    retreat = _translation(-approach, hand.parent_link, stamp, options.retreat_desired_m, options.retreat_min_m)
    return {
        "id": grasp_id,
        "pre_grasp_posture": _posture(hand, hand.max_opening_m, stamp, options),
        "grasp_posture": _posture(hand, ranked.pose.width_m, stamp, options),
        "grasp_pose": {"header": {"stamp": stamp, "frame_id": frame}, "pose": _pose(link)},
        "grasp_quality": float(ranked.score),
        "pre_grasp_approach": _translation(approach, hand.parent_link, stamp, options.approach_desired_m,
                                           options.approach_min_m),
        "post_grasp_retreat": retreat,
        "post_place_retreat": retreat,
        "max_contact_force": float(options.max_contact_force_n),
        "allowed_touch_objects": list(options.allowed_touch_objects),
    }


def hand_transforms_from(value: Any, fmt: GraspFormat | str, *, hand: HandProfile | str) -> NDArray[np.float64]:
    """(N, 4, 4) hand-to-cloud transforms (our hand frame) from grasps in ``fmt``.

    ``value`` is what :func:`export_grasps` returned (or the same read back from a file): the
    JSON dict, the ``moveit_msgs/Grasp`` dicts, graspnet rows or transforms. ``hand`` is the
    profile they were made with (it places the parent link and the TCP).

    Raises
    ------
    InputError
        ``value`` is not of the format's form.
    """
    chosen, profile = _format(fmt), _profile(hand)
    try:
        if chosen is GraspFormat.json:
            poses = [region["pose"] for region in value["grasps"]["after"]]
            return _transforms(np.array([p["quaternion_xyzw"] for p in poses], dtype=np.float64).reshape(-1, 4),
                               np.array([p["position_m"] for p in poses], dtype=np.float64).reshape(-1, 3))
        if chosen is GraspFormat.moveit:
            poses = [grasp["grasp_pose"]["pose"] for grasp in value]
            links = _transforms(
                np.array([[p["orientation"][k] for k in "xyzw"] for p in poses], dtype=np.float64).reshape(-1, 4),
                np.array([[p["position"][k] for k in "xyz"] for p in poses], dtype=np.float64).reshape(-1, 3))
            return links @ profile.link_from_hand
        array = np.asarray(value, dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"expected grasps in the {chosen.value} form, got {type(value).__name__} ({exc})") from None
    if chosen is GraspFormat.transforms:
        if array.ndim != 3 or array.shape[1:] != (4, 4) or not np.isfinite(array).all():
            raise InputError(f"expected transforms as finite (N, 4, 4) numbers, got shape {array.shape}")
        return array.copy()
    if array.ndim != 2 or array.shape[1] != 17 or not np.isfinite(array).all():
        raise InputError(f"expected graspnet rows as finite (N, 17) numbers, got shape {array.shape}")
    rotations = array[:, 4:13].reshape(-1, 3, 3) @ GRASPNET_FROM_HAND.T
    transforms = np.tile(np.eye(4), (len(array), 1, 1))
    transforms[:, :3, :3] = rotations
    transforms[:, :3, 3] = array[:, 13:16] - rotations @ profile.tcp_hand_m
    return transforms


def _transforms(quaternions_xyzw: NDArray[np.float64], positions_m: NDArray[np.float64]) -> NDArray[np.float64]:
    if len(quaternions_xyzw) != len(positions_m) or not (np.isfinite(quaternions_xyzw).all()
                                                        and np.isfinite(positions_m).all()):
        raise InputError("expected finite positions and quaternions, one of each per grasp")
    transforms = np.tile(np.eye(4), (len(positions_m), 1, 1))
    if len(positions_m):
        if np.any(np.linalg.norm(quaternions_xyzw, axis=1) < 1e-9):
            raise InputError("expected non-zero quaternions x y z w")
        transforms[:, :3, :3] = Rotation.from_quat(quaternions_xyzw).as_matrix()
    transforms[:, :3, 3] = positions_m
    return transforms


def encode_grasps(value: Any, fmt: GraspFormat | str) -> bytes:
    """The bytes of a file holding ``export_grasps(..., fmt)``: an ``.npy`` array (no pickles)
    for ``graspnet`` and ``transforms``, one JSON document and a newline for ``json`` and
    ``moveit``."""
    chosen = _format(fmt)
    if chosen in (GraspFormat.graspnet, GraspFormat.transforms):
        buffer = io.BytesIO()
        np.save(buffer, np.asarray(value, dtype=np.float64), allow_pickle=False)
        return buffer.getvalue()
    if not isinstance(value, Mapping | list):
        raise InputError(f"expected the {chosen.value} grasps as a dict or list, got {type(value).__name__}")
    return (json.dumps(value, allow_nan=False) + "\n").encode("utf-8")
