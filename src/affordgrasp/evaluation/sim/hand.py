"""The Franka hand in PyBullet: the hand and finger links of pybullet_data's ``franka_panda/panda.urdf``.

Frames
------
The URDF's ``panda_hand`` link is the simulated palm. Its z axis points from the palm towards
the fingertips and its fingers slide along its y axis (``panda_finger_joint1`` along +y,
``panda_finger_joint2`` along -y). The profile (``franka_hand.json``) states its TCP, approach
and closing axis in its ``parent_link`` (``panda_link8``), on which the URDF fixes
``panda_hand`` through ``panda_hand_joint`` (read from the URDF). So the product's hand frame
(:mod:`affordgrasp.geometry.hand`: x closing, z approach) sits in the simulated palm's frame
at ``palm_from_hand = inv(link_from_palm) @ profile.link_from_hand``, and a grasp whose hand
frame is ``T`` (table frame) puts the palm at ``T @ inv(palm_from_hand)``.

The URDF's own TCP is the centre of the finger pads' inner faces: the finger joints sit
:data:`FINGER_JOINT_Z_M` ahead of the palm and each pad's inner face spans
:data:`PAD_Z_RANGE_M` of its finger link, so it is ``FINGER_JOINT_Z_M + mean(PAD_Z_RANGE_M)``
ahead of the palm (:func:`tcp_depth_m`); the tests check it against the profile's, and place
the hand in PyBullet to check the pads' midpoint and the closing direction.

The hand floats: the palm is the URDF's base, held at its target pose by a fixed constraint
whose pose is moved to drive it (no arm, so no reachability limits).
"""

from __future__ import annotations

import functools
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import DatasetError, InputError
from affordgrasp.geometry.hand import HandProfile

__all__ = [
    "FINGER_JOINT_Z_M",
    "FINGER_LINKS",
    "PAD_Z_RANGE_M",
    "PALM_LINK",
    "FrankaHandURDF",
    "franka_hand_urdf",
    "palm_from_hand",
    "palm_pose",
    "tcp_depth_m",
]

#: The URDF links kept: the palm and the two fingers (the arm is dropped).
_KEPT_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
_KEPT_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
#: Link names of the fingers, in joint order.
FINGER_LINKS = ("panda_leftfinger", "panda_rightfinger")
#: Distance of the finger joints ahead of the palm along the approach, metres (panda.urdf).
FINGER_JOINT_Z_M = 0.0584
#: The pad's inner face along the finger link's z, metres (collision mesh finger.obj, the
#: vertices on its inner plane y = 0).
PAD_Z_RANGE_M = (0.0362, 0.0537)
#: The URDF link simulated as the palm, and the joint that fixes it on its parent link.
PALM_LINK = "panda_hand"
_PALM_JOINT = "panda_hand_joint"


def tcp_depth_m() -> float:
    """Distance from the URDF palm to the tool centre point along the approach, metres."""
    return FINGER_JOINT_Z_M + 0.5 * (PAD_Z_RANGE_M[0] + PAD_Z_RANGE_M[1])


@dataclass(frozen=True)
class FrankaHandURDF:
    """A hand-only URDF written from pybullet_data's Panda.

    Attributes
    ----------
    path
        The URDF file (its meshes named by absolute paths into pybullet_data).
    max_finger_m
        Travel of each finger from closed, metres (the joints' upper limit).
    finger_effort_n
        Each finger joint's effort limit in the URDF, newtons.
    palm_parent
        The link the palm is fixed on in the arm's URDF (``panda_link8``).
    parent_from_palm
        (4, 4): the palm's frame in that link's frame (``panda_hand_joint``'s origin).
    """

    path: Path
    max_finger_m: float
    finger_effort_n: float
    palm_parent: str
    parent_from_palm: NDArray[np.float64]


def _panda_urdf() -> Path:
    try:
        import pybullet_data
    except ImportError:
        raise DatasetError("expected pybullet installed (pip install 'affordgrasp[data]'), got none") from None
    path = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    if not path.is_file():
        raise DatasetError(f"{path}: expected pybullet_data's Franka Panda URDF, got no such file")
    return path


@functools.cache
def franka_hand_urdf() -> FrankaHandURDF:
    """The hand-only URDF, written once per process into a temporary folder.

    Raises
    ------
    DatasetError
        pybullet_data or its Panda URDF is missing or not the expected layout.
    """
    source = _panda_urdf()
    try:
        root = ET.parse(source).getroot()
    except ET.ParseError as exc:
        raise DatasetError(f"{source}: expected a URDF, got {exc}") from None
    robot = ET.Element("robot", {"name": "franka_hand"})
    links = {link.get("name"): link for link in root.findall("link")}
    joints = {joint.get("name"): joint for joint in root.findall("joint")}
    missing = [n for n in (*_KEPT_LINKS, *_KEPT_JOINTS) if n not in links and n not in joints]
    if missing:
        raise DatasetError(f"{source}: expected the links and joints {', '.join(missing)}, got none")
    for name in _KEPT_LINKS:
        link = links[name]
        for mesh in link.iter("mesh"):
            filename = mesh.get("filename", "")
            mesh.set("filename", str(source.parent / filename.removeprefix("package://")))
        robot.append(link)
    limits = []
    for name in _KEPT_JOINTS:
        joint = joints[name]
        for mimic in joint.findall("mimic"):  # PyBullet ignores mimic joints: both fingers are driven
            joint.remove(mimic)
        limit = joint.find("limit")
        if limit is None:
            raise DatasetError(f"{source}: expected a limit on {name}, got none")
        limits.append((float(limit.get("upper", "nan")), float(limit.get("effort", "nan"))))
        robot.append(joint)
    fixing = joints.get(_PALM_JOINT)
    parent = None if fixing is None else fixing.find("parent")
    if fixing is None or parent is None or fixing.find("origin") is None:
        raise DatasetError(f"{source}: expected the joint {_PALM_JOINT} with a parent and an origin, got none")
    folder = Path(tempfile.mkdtemp(prefix="affordgrasp-franka-"))
    path = folder / "franka_hand.urdf"
    path.write_bytes(ET.tostring(robot, encoding="utf-8"))
    return FrankaHandURDF(path=path, max_finger_m=min(u for u, _ in limits),
                          finger_effort_n=min(e for _, e in limits), palm_parent=str(parent.get("link")),
                          parent_from_palm=_origin(fixing.find("origin")))


def _origin(element: ET.Element | None) -> NDArray[np.float64]:
    """(4, 4) of a URDF ``origin`` (``xyz``, fixed-axis ``rpy``)."""
    from scipy.spatial.transform import Rotation

    xyz = [float(v) for v in (element.get("xyz", "0 0 0") if element is not None else "0 0 0").split()]
    rpy = [float(v) for v in (element.get("rpy", "0 0 0") if element is not None else "0 0 0").split()]
    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    transform[:3, 3] = xyz
    return transform


def palm_from_hand(hand: HandProfile) -> NDArray[np.float64]:
    """(4, 4): the product's hand frame in the simulated palm's frame, from the profile's robot
    frames (:attr:`HandProfile.link_from_hand`, stated in its ``parent_link``).

    Raises
    ------
    InputError
        The profile's ``parent_link`` is neither the palm nor the link the URDF fixes it on.
    """
    urdf = franka_hand_urdf()
    if hand.parent_link == PALM_LINK:
        parent_from_palm = np.eye(4)
    elif hand.parent_link == urdf.palm_parent:
        parent_from_palm = urdf.parent_from_palm
    else:
        raise InputError(f"expected a hand profile whose parent_link is {PALM_LINK} or {urdf.palm_parent} "
                         f"(the Franka hand's), got {hand.parent_link!r}")
    return np.linalg.inv(parent_from_palm) @ hand.link_from_hand


def palm_pose(position_m: NDArray[np.float64], rotation: NDArray[np.float64],
              palm_from_hand_: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(position, rotation)`` of the simulated palm for a grasp whose hand frame has its origin at
    ``position_m`` and its axes as ``rotation``'s columns (same frame)."""
    hand = np.eye(4)
    hand[:3, :3], hand[:3, 3] = rotation, position_m
    palm = hand @ np.linalg.inv(palm_from_hand_)
    return palm[:3, 3], palm[:3, :3]
