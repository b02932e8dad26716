"""Affordance checks on an executed grasp: does the hand leave free the part the affordance needs?

The checks read the closed fingers' collision vertices placed on the object at its start pose
(:attr:`~affordgrasp.evaluation.sim.execute.GraspOutcome.finger_points_m`) against the object's
real surface, table frame (z up, the table at z = 0); ``h`` is the object's height. The parts
(written down in ``affordgrasp/data/LABELLING.md``, section 10):

``to_contain`` -- the opening
    Points above ``(1 - opening_depth) h`` inside the rim: the horizontal convex hull of the
    surface's vertices in that top band, inset by ``rim_inset_m``. Fingers in it would block
    the opening. Also the object must stay upright: tilt after lift and hold below
    ``max_tilt_deg``.
``to_eat``, ``to_squeeze`` -- the top
    The band above ``(1 - top_band) h`` over the object's horizontal footprint grown by
    ``footprint_margin_m``: the end opened, bitten or squeezed out of.
``to_hand_over`` -- a free end
    Along the object's longest horizontal axis, the fingers' points over the object must
    leave a third of its length free at one end or the other, for the receiving hand.
Other affordances (``to_clean``, ``to_wear``, ``to_brush``) have no part checked.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, Delaunay, QhullError

from affordgrasp.errors import InputError
from affordgrasp.evaluation.sim.objects import SimObject

__all__ = ["CHECKED", "CheckOptions", "PartCheck", "check_part", "in_opening"]

#: Affordances with a part checked.
CHECKED = ("to_contain", "to_eat", "to_squeeze", "to_hand_over")


@dataclass(frozen=True)
class CheckOptions:
    """Sizes of the parts (see the module docstring)."""

    opening_depth: float = 0.25
    rim_inset_m: float = 0.003
    max_tilt_deg: float = 15.0
    top_band: float = 0.2
    footprint_margin_m: float = 0.01
    free_end: float = 1.0 / 3.0

    def __post_init__(self) -> None:
        for name in ("opening_depth", "top_band", "free_end"):
            if not 0 < getattr(self, name) < 1:
                raise InputError(f"expected {name} in (0, 1), got {getattr(self, name)!r}")
        if not (self.rim_inset_m >= 0 and self.footprint_margin_m >= 0 and self.max_tilt_deg > 0):
            raise InputError("expected rim_inset_m, footprint_margin_m >= 0 and max_tilt_deg > 0")


@dataclass(frozen=True)
class PartCheck:
    """The part an affordance needs, and whether the grasp left it free.

    ``part`` names it (None when the affordance has none checked); ``free`` is None when there
    was nothing to check (no part, or the grasp never closed); ``upright`` is for containers.
    """

    affordance: str
    part: str | None
    free: bool | None
    upright: bool | None = None


def _inside_2d(points: NDArray[np.float64], polygon: NDArray[np.float64]) -> NDArray[np.bool_]:
    try:
        return Delaunay(polygon).find_simplex(points) >= 0
    except QhullError:
        return np.zeros(len(points), dtype=bool)


def _top_band(obj: SimObject, fraction: float) -> NDArray[np.float64]:
    """(m, 2) the horizontal coordinates of the vertices above ``(1 - fraction) h``."""
    return obj.vertices_m[obj.vertices_m[:, 2] >= (1 - fraction) * obj.height_m, :2]


def in_opening(points_m: NDArray[np.float64], obj: SimObject, options: CheckOptions = CheckOptions()
               ) -> NDArray[np.bool_]:
    """(p,) bool: which points (table frame) lie in the container's opening."""
    rim = _top_band(obj, options.opening_depth)
    if len(rim) < 3:
        return np.zeros(len(points_m), dtype=bool)
    try:
        hull = rim[ConvexHull(rim).vertices]
    except QhullError:
        return np.zeros(len(points_m), dtype=bool)
    centre = hull.mean(axis=0)
    radius = np.linalg.norm(hull - centre, axis=1).min()
    inset = hull if radius <= 0 else centre + (hull - centre) * max(0.0, 1 - options.rim_inset_m / radius)
    high = points_m[:, 2] >= (1 - options.opening_depth) * obj.height_m
    return high & _inside_2d(points_m[:, :2], inset)


def _over_top(points_m: NDArray[np.float64], obj: SimObject, options: CheckOptions) -> NDArray[np.bool_]:
    low, high = obj.vertices_m[:, :2].min(axis=0), obj.vertices_m[:, :2].max(axis=0)
    margin = options.footprint_margin_m
    over = np.all((points_m[:, :2] >= low - margin) & (points_m[:, :2] <= high + margin), axis=1)
    return over & (points_m[:, 2] >= (1 - options.top_band) * obj.height_m)


def _free_end(points_m: NDArray[np.float64], obj: SimObject, options: CheckOptions) -> bool:
    flat = obj.vertices_m[:, :2] - obj.vertices_m[:, :2].mean(axis=0)
    _, vectors = np.linalg.eigh(flat.T @ flat)
    axis = vectors[:, -1]
    along = flat @ axis
    lo, hi = along.min(), along.max()
    margin = options.footprint_margin_m
    low, high = obj.vertices_m.min(axis=0) - margin, obj.vertices_m.max(axis=0) + margin
    over = np.all((points_m >= low) & (points_m <= high), axis=1)
    if not over.any():
        return True
    s = ((points_m[over, :2] - obj.vertices_m[:, :2].mean(axis=0)) @ axis - lo) / max(hi - lo, 1e-9)
    return bool(s.max() <= 1 - options.free_end or s.min() >= options.free_end)


def check_part(affordances: tuple[str, ...], obj: SimObject, finger_points_m: NDArray[np.float64] | None,
               tilt_deg: float | None, options: CheckOptions = CheckOptions()) -> PartCheck:
    """The check of the object's affordances: ``to_contain`` when it lists it, else its first."""
    affordance = "to_contain" if "to_contain" in affordances else affordances[0]
    if affordance not in CHECKED:
        return PartCheck(affordance, None, None)
    if finger_points_m is None:
        part = {"to_contain": "opening", "to_hand_over": "free end"}.get(affordance, "top")
        return PartCheck(affordance, part, None)
    points = np.asarray(finger_points_m, dtype=np.float64)
    if affordance == "to_contain":
        upright = None if tilt_deg is None else bool(tilt_deg < options.max_tilt_deg)
        return PartCheck(affordance, "opening", not bool(in_opening(points, obj, options).any()), upright)
    if affordance == "to_hand_over":
        return PartCheck(affordance, "free end", _free_end(points, obj, options))
    return PartCheck(affordance, "top", not bool(_over_top(points, obj, options).any()))
