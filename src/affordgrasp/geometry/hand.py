"""The end-effector (thesis 3.3): hand profiles as data, and the hand superellipsoid H.

Hand frame
----------
Right-handed, origin at the palm centre:

* ``z`` is the approach direction, from the hand towards the object;
* ``x`` is the closing axis, along which the fingers (or jaws) close;
* ``y = z x x``.

A pose's ``rotation`` holds these axes as columns, expressed in the superquadric's cloud frame,
so ``p_cloud = rotation @ p_hand + position_m``. Quaternions are ``x y z w`` (ROS order).
:mod:`affordgrasp.geometry.poses` places this frame on an object.

The tool centre point (TCP), the point midway between the fingertips at which the hand closes,
is ``(0, 0, grasp_depth_m)`` in the hand frame: a pose puts it inside the object, where the
fingers are to close across it (:mod:`affordgrasp.geometry.poses`).

The robot's own frames
----------------------
A robot commands its hand through the frame of a link of its own (MoveIt's end-effector
``parent_link``, e.g. ``panda_link8`` for the Franka hand), whose axes need not be the hand
frame's. A profile states, in that link's frame (metres, unit vectors):

* ``tcp_m``: the TCP;
* ``approach_axis``: the hand frame's ``z``;
* ``closing_axis``: the hand frame's ``x`` (orthogonal to the approach).

So the hand frame sits in the link frame with axes ``[closing, approach x closing, approach]``
and origin ``tcp_m - grasp_depth_m * approach_axis`` (:attr:`HandProfile.link_from_hand`,
a 4x4 transform); the link's pose of a grasp is ``hand_pose @ inv(link_from_hand)``.

A profile also names the finger joints (``finger_joints``) and how the opening maps onto them:
each joint goes to ``at_zero + per_metre * opening_m`` (joint units: metres for prismatic
joints, radians for revolute ones), with the opening clipped to the hand's range first. The
Franka hand's two prismatic joints each travel half the opening: ``at_zero`` 0, ``per_metre``
0.5.

Profiles
--------
A profile gives H's semi-axes along the hand frame's axes and its exponents, the range of
widths the hand can close on, how deep the fingers reach past the palm, and the robot frames
above. The packaged ones are JSON files under ``affordgrasp/data/hands``; :func:`load_hand`
also reads a user's file (a regular file of at most :data:`MAX_PROFILE_BYTES`).

The hand's solid parts
----------------------
For the feasibility of a pose (:mod:`affordgrasp.geometry.poses`) a profile may state the hand's
solid parts as axis-aligned boxes in the hand frame, each ``[[x, y, z] min, [x, y, z] max]`` in
metres:

* ``body_box_m``: the palm and the housing behind it (for a parallel-jaw gripper the housing
  is usually far longer along the closing axis than the jaws' opening);
* ``finger_box_m``: one finger (jaw) of a hand closed to opening 0, on the ``+x`` side, its
  inner face at ``x = 0``; at opening ``w`` it sits ``w / 2`` further along ``+x`` and the
  other finger is its mirror image in the plane ``x = 0``.

Without them (the default) a pose's feasibility only checks the opening and the support.

A profile without the robot keys still loads, with these defaults: ``parent_link`` the
profile's name, ``tcp_m`` ``[0, 0, grasp_depth_m]``, ``approach_axis`` ``[0, 0, 1]``,
``closing_axis`` ``[1, 0, 0]`` (the link frame is the hand frame itself), and no finger
joints (grasp postures then name no joints).
"""

from __future__ import annotations

import json
import math
import stat
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp.errors import InputError
from affordgrasp.geometry.superquadric import LIMITS

__all__ = ["MAX_PROFILE_BYTES", "FingerJoint", "HandProfile", "available_hands", "load_hand"]

_BOX_KEYS = ("body_box_m", "finger_box_m")

#: Largest hand profile file :func:`load_hand` reads, bytes (the shipped ones are about 2 kB).
MAX_PROFILE_BYTES = 1_000_000

_HANDS_DIR = ("data", "hands")
_LENGTH_KEYS = ("min_opening_m", "max_opening_m", "finger_depth_m", "grasp_depth_m")
# Cosine between the stated approach and closing axes above which they do not count as orthogonal.
_ORTHOGONAL_TOL = 1e-6


@dataclass(frozen=True)
class FingerJoint:
    """One finger joint and how the hand's opening drives it.

    Attributes
    ----------
    name
        The joint's name in the robot's description (URDF).
    at_zero
        Joint position at opening 0 (metres for a prismatic joint, radians for a revolute one).
    per_metre
        Change of the joint position per metre of opening.
    """

    name: str
    at_zero: float
    per_metre: float

    def position(self, opening_m: float) -> float:
        """The joint position at ``opening_m`` metres of opening."""
        return self.at_zero + self.per_metre * opening_m


@dataclass(frozen=True, eq=False)
class HandProfile:
    """An end-effector, as far as grasp placement and a robot's grasp messages need it.

    Built by :func:`load_hand`; the module docstring gives the frames.

    Attributes
    ----------
    name
        Profile name (the file stem of the built-in profiles).
    semi_axes_m
        (3,) float, metres: semi-axes of the hand superellipsoid H along the hand frame's
        x (closing), y and z (approach) axes.
    exponents
        (2,) float: ``(e1, e2)`` of H, as in thesis eq. 3.1.
    min_opening_m, max_opening_m
        Narrowest and widest object width the hand can close on, metres.
    finger_depth_m
        Palm-to-fingertip depth along the approach, metres.
    grasp_depth_m
        Distance from the palm centre to the TCP (the centre of H, midway between the finger
        pads) along the approach, metres; at most ``finger_depth_m``.
    source
        Where the numbers come from, by name.
    description
        One line about the hand.
    estimated
        Names of the fields that are estimates rather than published figures.
    parent_link
        Name of the robot link whose frame the robot commands the hand by.
    tcp_m
        (3,) float, metres: the TCP in the parent link's frame.
    approach_axis, closing_axis
        (3,) unit vectors: the hand frame's z and x axes in the parent link's frame.
    finger_joints
        The finger joints driven by the opening, in the order grasp postures list them.
    body_box_m, finger_box_m
        (2, 3) float, metres, hand frame: min and max corners of the palm-and-housing box and of
        one finger's box at opening 0 (module docstring), or None when the profile has none.
    """

    name: str
    semi_axes_m: NDArray[np.float64]
    exponents: NDArray[np.float64]
    min_opening_m: float
    max_opening_m: float
    finger_depth_m: float
    grasp_depth_m: float
    source: str
    description: str = ""
    estimated: tuple[str, ...] = ()
    parent_link: str = ""
    tcp_m: NDArray[np.float64] | None = None
    approach_axis: NDArray[np.float64] | None = None
    closing_axis: NDArray[np.float64] | None = None
    finger_joints: tuple[FingerJoint, ...] = ()
    body_box_m: NDArray[np.float64] | None = None
    finger_box_m: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        # Direct construction gets the documented defaults, as a file without the keys does.
        defaults = {"parent_link": self.parent_link or self.name,
                    "tcp_m": np.array([0.0, 0.0, self.grasp_depth_m]) if self.tcp_m is None else self.tcp_m,
                    "approach_axis": np.array([0.0, 0.0, 1.0]) if self.approach_axis is None else self.approach_axis,
                    "closing_axis": np.array([1.0, 0.0, 0.0]) if self.closing_axis is None else self.closing_axis}
        for key, value in defaults.items():
            object.__setattr__(self, key, value)
        for key in ("semi_axes_m", "exponents", "tcp_m", "approach_axis", "closing_axis"):
            array = np.array(getattr(self, key), dtype=np.float64)
            array.setflags(write=False)
            object.__setattr__(self, key, array)
        for key in _BOX_KEYS:
            if getattr(self, key) is not None:
                box = np.array(getattr(self, key), dtype=np.float64)
                if box.shape != (2, 3) or not np.all(np.isfinite(box)) or np.any(box[0] >= box[1]):
                    raise InputError(f"expected {key} as [min, max] corners of 3 finite numbers each with "
                                     f"min < max, got {box.tolist()}")
                box.setflags(write=False)
                object.__setattr__(self, key, box)

    def solid_boxes(self, opening_m: float) -> NDArray[np.float64]:
        """(k, 2, 3) metres, hand frame: min and max corners of the hand's solid parts with the
        fingers at ``opening_m`` (clipped to the hand's range): the body box, then the ``+x``
        and the ``-x`` finger; k is 0 to 3, as the profile states them."""
        opening = min(max(float(opening_m), self.min_opening_m), self.max_opening_m)
        boxes = [] if self.body_box_m is None else [self.body_box_m]
        if self.finger_box_m is not None:
            plus = self.finger_box_m + np.array([0.5 * opening, 0.0, 0.0])
            minus = plus * np.array([-1.0, 1.0, 1.0])
            boxes += [plus, np.stack([np.minimum(*minus), np.maximum(*minus)])]
        return np.array(boxes, dtype=np.float64).reshape(-1, 2, 3)

    @property
    def tcp_hand_m(self) -> NDArray[np.float64]:
        """(3,) metres: the TCP in the hand frame, ``(0, 0, grasp_depth_m)``."""
        return np.array([0.0, 0.0, self.grasp_depth_m])

    @property
    def link_from_hand(self) -> NDArray[np.float64]:
        """(4, 4): the hand frame in the parent link's frame (``p_link = T @ p_hand``)."""
        transform = np.eye(4)
        transform[:3, :3] = np.stack(
            [self.closing_axis, np.cross(self.approach_axis, self.closing_axis), self.approach_axis], axis=1)
        transform[:3, 3] = self.tcp_m - self.grasp_depth_m * self.approach_axis
        return transform

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the finger joints, in posture order."""
        return tuple(joint.name for joint in self.finger_joints)

    def joint_positions(self, opening_m: float) -> NDArray[np.float64]:
        """(k,) finger joint positions for an opening of ``opening_m`` metres, clipped to the
        hand's ``[min_opening_m, max_opening_m]`` first."""
        opening = _finite_float(float(opening_m) if isinstance(opening_m, np.number) else opening_m)
        if opening is None:
            raise InputError(f"expected opening_m as a finite number of metres, got {opening_m!r}")
        opening = min(max(opening, self.min_opening_m), self.max_opening_m)
        return np.array([joint.position(opening) for joint in self.finger_joints], dtype=np.float64)


def available_hands() -> tuple[str, ...]:
    """Names of the hand profiles shipped with the package, sorted."""
    folder = resources.files("affordgrasp").joinpath(*_HANDS_DIR)
    stems = (item.name.removesuffix(".json") for item in folder.iterdir() if item.name.endswith(".json"))
    return tuple(sorted(stems))


def load_hand(name_or_path: str | Path = "icub") -> HandProfile:
    """Load a hand profile by built-in name (``available_hands()``) or from a JSON file.

    A string containing a path separator or ending in ``.json`` (or any ``Path``) is read
    as a file: a regular file (not a device, pipe or folder) of at most
    :data:`MAX_PROFILE_BYTES` bytes of UTF-8. The JSON object needs the keys ``name``,
    ``semi_axes_m`` (3 numbers), ``exponents`` (2 numbers), ``min_opening_m``,
    ``max_opening_m``, ``finger_depth_m``, ``grasp_depth_m`` (metres) and ``source``;
    ``description``, ``estimated`` (a list of key names), ``parent_link`` (a string),
    ``tcp_m``, ``approach_axis``, ``closing_axis`` (3 numbers each, in the parent link's
    frame; the axes need not be unit length but must be orthogonal) and ``finger_joints``
    (a list of ``{"name", "at_zero", "per_metre"}``) are optional, with the defaults of the
    module docstring; so are ``body_box_m`` and ``finger_box_m`` (two lists of 3 numbers each,
    the min and the max corner, min < max).

    Raises
    ------
    InputError
        Unknown name (the message lists the available ones), missing, unreadable, oversized
        or non-regular file, invalid JSON, or a missing or invalid key (the message names
        the file and the key).
    """
    as_text = str(name_or_path)
    if isinstance(name_or_path, Path) or "/" in as_text or "\\" in as_text or as_text.endswith(".json"):
        path = Path(name_or_path)
        text = _read_profile_file(path)
        origin = str(path)
    else:
        names = available_hands()
        if as_text not in names:
            raise InputError(f"expected a hand profile among {', '.join(names)}, got {as_text!r}")
        resource = resources.files("affordgrasp").joinpath(*_HANDS_DIR, f"{as_text}.json")
        text = resource.read_text(encoding="utf-8")
        origin = str(resource)
    return _parse_profile(text, origin)


def _read_profile_file(path: Path) -> str:
    """The text of a profile file, refusing what is not a small regular file before reading it."""
    try:
        info = path.stat()
    except FileNotFoundError:
        raise InputError(f"{path}: hand profile file not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the hand profile ({exc.strerror or exc})") from None
    if not stat.S_ISREG(info.st_mode):
        kinds = ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                 (stat.S_ISFIFO, "a pipe"), (stat.S_ISSOCK, "a socket"))
        kind = next((name for test, name in kinds if test(info.st_mode)), "a special file")
        raise InputError(f"{path}: expected a hand profile as a regular JSON file, got {kind}")
    try:
        with path.open("rb") as stream:  # the size may change after stat: read one byte past the cap
            data = stream.read(MAX_PROFILE_BYTES + 1)
    except OSError as exc:
        raise InputError(f"{path}: cannot read the hand profile ({exc.strerror or exc})") from None
    if len(data) > MAX_PROFILE_BYTES:
        raise InputError(f"{path}: expected a hand profile of at most {MAX_PROFILE_BYTES} bytes, got more")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: expected a hand profile in UTF-8, got byte {exc.start} undecodable") from None


def _parse_profile(text: str, origin: str) -> HandProfile:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{origin}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    except (ValueError, RecursionError) as exc:  # integers past Python's digit limit; deep nesting
        reason = "nested too deeply" if isinstance(exc, RecursionError) else str(exc).split(";")[0]
        raise InputError(f"{origin}: not valid JSON ({reason})") from None
    if not isinstance(data, dict):
        raise InputError(f"{origin}: expected a JSON object, got {type(data).__name__}")

    def require(key: str) -> Any:
        if key not in data:
            raise InputError(f"{origin}: missing key {key!r}")
        return data[key]

    def text_field(key: str, *, required: bool, default: str = "") -> str:
        value = require(key) if required else data.get(key, default)
        if not isinstance(value, str) or (required and not value.strip()):
            kind = "a non-empty string" if required else "a string"
            raise InputError(f"{origin}: expected {key!r} as {kind}, got {_shown(value)}")
        return value

    def vector(key: str, size: int, default: ArrayLike | None = None) -> NDArray[np.float64]:
        value = require(key) if default is None else data.get(key, default)
        numbers = [_finite_float(v) for v in value] if isinstance(value, list) else []
        if len(numbers) != size or any(v is None for v in numbers):
            raise InputError(f"{origin}: expected {key!r} as {size} finite numbers, got {_shown(value)}")
        return np.asarray(numbers, dtype=np.float64)

    def length(key: str) -> float:
        value = require(key)
        number = _finite_float(value)
        if number is None or number < 0:
            raise InputError(
                f"{origin}: expected {key!r} as a non-negative number of metres, got {_shown(value)}"
            )
        return number

    semi_axes = vector("semi_axes_m", 3)
    if np.any(semi_axes < LIMITS.scale_min_m):
        raise InputError(
            f"{origin}: expected 'semi_axes_m' >= {LIMITS.scale_min_m} m, got {semi_axes.tolist()}"
        )
    exponents = vector("exponents", 2)
    if np.any(exponents < LIMITS.exponent_min) or np.any(exponents > LIMITS.exponent_max):
        raise InputError(
            f"{origin}: expected 'exponents' in [{LIMITS.exponent_min}, {LIMITS.exponent_max}], "
            f"got {exponents.tolist()}"
        )
    lengths = {key: length(key) for key in _LENGTH_KEYS}
    if lengths["max_opening_m"] <= 0 or lengths["min_opening_m"] > lengths["max_opening_m"]:
        raise InputError(
            f"{origin}: expected 0 <= 'min_opening_m' <= 'max_opening_m' with a positive maximum, "
            f"got {lengths['min_opening_m']} and {lengths['max_opening_m']}"
        )
    if lengths["grasp_depth_m"] > lengths["finger_depth_m"]:
        raise InputError(
            f"{origin}: expected 'grasp_depth_m' <= 'finger_depth_m', "
            f"got {lengths['grasp_depth_m']} and {lengths['finger_depth_m']}"
        )
    estimated = data.get("estimated", [])
    known = set(data) - {"estimated"}
    if not isinstance(estimated, list) or not all(isinstance(k, str) and k in known for k in estimated):
        raise InputError(
            f"{origin}: expected 'estimated' as a list of the profile's keys, got {_shown(estimated)}"
        )
    name = text_field("name", required=True)
    parent_link = text_field("parent_link", required=False, default=name)
    if not parent_link.strip():
        raise InputError(f"{origin}: expected 'parent_link' as a non-empty string, got {parent_link!r}")
    approach = _unit(vector("approach_axis", 3, [0.0, 0.0, 1.0]), "approach_axis", origin)
    closing = _unit(vector("closing_axis", 3, [1.0, 0.0, 0.0]), "closing_axis", origin)
    if abs(float(approach @ closing)) > _ORTHOGONAL_TOL:
        raise InputError(f"{origin}: expected 'approach_axis' and 'closing_axis' orthogonal, "
                         f"got a cosine of {float(approach @ closing):.3g} between them")
    return HandProfile(
        name=name,
        semi_axes_m=semi_axes,
        exponents=exponents,
        source=text_field("source", required=True),
        description=text_field("description", required=False),
        estimated=tuple(estimated),
        parent_link=parent_link,
        tcp_m=vector("tcp_m", 3, [0.0, 0.0, lengths["grasp_depth_m"]]),
        approach_axis=approach,
        closing_axis=closing,
        finger_joints=_finger_joints(data.get("finger_joints", []), origin),
        **{key: _box(data.get(key), key, origin) for key in _BOX_KEYS},
        **lengths,
    )


def _box(value: Any, key: str, origin: str) -> NDArray[np.float64] | None:
    """A ``[[min x, y, z], [max x, y, z]]`` box, or None when the key is absent."""
    if value is None:
        return None
    rows = value if isinstance(value, list) and len(value) == 2 else []
    numbers = [[_finite_float(v) for v in row] if isinstance(row, list) else [] for row in rows]
    if len(numbers) != 2 or any(len(row) != 3 or None in row for row in numbers):
        raise InputError(f"{origin}: expected {key!r} as two lists of 3 finite numbers (min and max corner), "
                         f"got {_shown(value)}")
    box = np.asarray(numbers, dtype=np.float64)
    if np.any(box[0] >= box[1]):
        raise InputError(f"{origin}: expected {key!r} with each min below its max, got {box.tolist()}")
    return box


def _unit(vector: NDArray[np.float64], key: str, origin: str) -> NDArray[np.float64]:
    norm = math.hypot(*vector)  # no overflow for components near the float limit
    if not (norm > 1e-9 and math.isfinite(norm)):
        raise InputError(f"{origin}: expected {key!r} as a non-zero direction, got {vector.tolist()}")
    return vector / norm


def _finger_joints(value: Any, origin: str) -> tuple[FingerJoint, ...]:
    expected = (f"{origin}: expected 'finger_joints' as a list of objects with a non-empty 'name' and "
                f"numbers 'at_zero' and 'per_metre', got")
    if not isinstance(value, list):
        raise InputError(f"{expected} {_shown(value)}")
    joints = []
    for item in value:
        if not (isinstance(item, dict) and set(item) == {"name", "at_zero", "per_metre"}):
            raise InputError(f"{expected} {_shown(item)}")
        name, at_zero, per_metre = item["name"], _finite_float(item["at_zero"]), _finite_float(item["per_metre"])
        if not (isinstance(name, str) and name.strip()) or at_zero is None or per_metre is None:
            raise InputError(f"{expected} {_shown(item)}")
        joints.append(FingerJoint(name=name, at_zero=at_zero, per_metre=per_metre))
    names = [joint.name for joint in joints]
    if len(set(names)) != len(names):
        raise InputError(f"{origin}: expected 'finger_joints' with distinct names, got {names}")
    return tuple(joints)


def _finite_float(value: Any) -> float | None:
    """``value`` as a finite float, or None when it is not a JSON number or not finite (an
    integer too large for a float included)."""
    if not isinstance(value, int | float) or isinstance(value, bool):
        return None
    try:
        number = float(value)
    except OverflowError:
        return None
    return number if math.isfinite(number) else None


def _shown(value: Any, limit: int = 80) -> str:
    """``repr(value)``, cut to ``limit`` characters (a profile may hold huge values)."""
    try:
        text = repr(value)
    except ValueError:  # an integer past Python's digit limit for str()
        return f"an integer of more than {limit} digits"
    return text if len(text) <= limit else text[:limit] + "..."
