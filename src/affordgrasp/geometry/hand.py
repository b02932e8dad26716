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

Profiles
--------
A profile gives H's semi-axes along the hand frame's axes and its exponents, the range of
widths the hand can close on, and how deep the fingers reach past the palm. The packaged ones
are JSON files under ``affordgrasp/data/hands``; :func:`load_hand` also reads a user's file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp.errors import InputError
from affordgrasp.geometry.superquadric import LIMITS

__all__ = ["HandProfile", "available_hands", "load_hand"]

_HANDS_DIR = ("data", "hands")
_LENGTH_KEYS = ("min_opening_m", "max_opening_m", "finger_depth_m", "grasp_depth_m")


@dataclass(frozen=True, eq=False)
class HandProfile:
    """An end-effector, as far as grasp placement needs it. Built by :func:`load_hand`.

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
        Distance from the palm centre to the contact point (the centre of H) along the
        approach, metres; at most ``finger_depth_m``.
    source
        Where the numbers come from, by name.
    description
        One line about the hand.
    estimated
        Names of the fields that are estimates rather than published figures.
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

    def __post_init__(self) -> None:
        self.semi_axes_m.setflags(write=False)
        self.exponents.setflags(write=False)


def available_hands() -> tuple[str, ...]:
    """Names of the hand profiles shipped with the package, sorted."""
    folder = resources.files("affordgrasp").joinpath(*_HANDS_DIR)
    stems = (item.name.removesuffix(".json") for item in folder.iterdir() if item.name.endswith(".json"))
    return tuple(sorted(stems))


def load_hand(name_or_path: str | Path = "icub") -> HandProfile:
    """Load a hand profile by built-in name (``available_hands()``) or from a JSON file.

    A string containing a path separator or ending in ``.json`` (or any ``Path``) is read
    as a file. The JSON object needs the keys ``name``, ``semi_axes_m`` (3 numbers),
    ``exponents`` (2 numbers), ``min_opening_m``, ``max_opening_m``, ``finger_depth_m``,
    ``grasp_depth_m`` (metres) and ``source``; ``description`` and ``estimated`` (a list of
    key names) are optional.

    Raises
    ------
    InputError
        Unknown name (the message lists the available ones), missing file, invalid JSON,
        or a missing or invalid key (the message names the file and the key).
    """
    as_text = str(name_or_path)
    if isinstance(name_or_path, Path) or "/" in as_text or "\\" in as_text or as_text.endswith(".json"):
        path = Path(name_or_path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise InputError(f"{path}: hand profile file not found") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"{path}: cannot read the hand profile ({exc})") from None
        origin = str(path)
    else:
        names = available_hands()
        if as_text not in names:
            raise InputError(f"expected a hand profile among {', '.join(names)}, got {as_text!r}")
        resource = resources.files("affordgrasp").joinpath(*_HANDS_DIR, f"{as_text}.json")
        text = resource.read_text(encoding="utf-8")
        origin = str(resource)
    return _parse_profile(text, origin)


def _parse_profile(text: str, origin: str) -> HandProfile:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{origin}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise InputError(f"{origin}: expected a JSON object, got {type(data).__name__}")

    def require(key: str) -> Any:
        if key not in data:
            raise InputError(f"{origin}: missing key {key!r}")
        return data[key]

    def text_field(key: str, *, required: bool) -> str:
        value = require(key) if required else data.get(key, "")
        if not isinstance(value, str) or (required and not value.strip()):
            kind = "a non-empty string" if required else "a string"
            raise InputError(f"{origin}: expected {key!r} as {kind}, got {value!r}")
        return value

    def vector(key: str, size: int) -> NDArray[np.float64]:
        value = require(key)
        if (
            not isinstance(value, list)
            or len(value) != size
            or not all(_is_number(v) for v in value)
            or not all(np.isfinite(value))
        ):
            raise InputError(f"{origin}: expected {key!r} as {size} finite numbers, got {value!r}")
        return np.asarray(value, dtype=np.float64)

    def length(key: str) -> float:
        value = require(key)
        if not (_is_number(value) and np.isfinite(value) and value >= 0):
            raise InputError(
                f"{origin}: expected {key!r} as a non-negative number of metres, got {value!r}"
            )
        return float(value)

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
            f"{origin}: expected 'estimated' as a list of the profile's keys, got {estimated!r}"
        )
    return HandProfile(
        name=text_field("name", required=True),
        semi_axes_m=semi_axes,
        exponents=exponents,
        source=text_field("source", required=True),
        description=text_field("description", required=False),
        estimated=tuple(estimated),
        **lengths,
    )


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)
