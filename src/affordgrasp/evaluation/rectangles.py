"""Grasp rectangles in a Cornell image: their geometry and how much two of them overlap.

Conventions
-----------
Pixels: ``(x, y)`` = (column, row), x right, y down, pixel centres at integer coordinates
(OpenCV). Angles are measured in these axes, so a positive angle turns clockwise on screen.
A rectangle follows the data set's vertex order (see :mod:`affordgrasp.datasets.cornell`):
edge v0->v1 lies along a gripper plate (its length is ``height_px``), edge v1->v2 spans the
opening (``width_px``) and gives the closing direction ``angle_rad``, wrapped to
(-pi/2, pi/2] since a parallel gripper closes both ways.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp.errors import InputError

__all__ = ["GraspRectangle", "angle_difference_rad", "rectangle_iou", "wrap_angle_rad"]


def wrap_angle_rad(angle_rad: float) -> float:
    """``angle_rad`` modulo pi, in (-pi/2, pi/2]."""
    wrapped = math.pi / 2 - (math.pi / 2 - float(angle_rad)) % math.pi
    # float modulo can round up to exactly pi for a tiny negative argument
    return wrapped + math.pi if wrapped <= -math.pi / 2 else wrapped


def angle_difference_rad(a_rad: float, b_rad: float) -> float:
    """Difference of two closing directions modulo pi, in [0, pi/2]."""
    d = abs(float(a_rad) - float(b_rad)) % math.pi
    return min(d, math.pi - d)


@dataclass(frozen=True, eq=False)
class GraspRectangle:
    """A gripper in the image, as the data set draws one.

    Attributes
    ----------
    centre_px
        (2,) float: (x, y) of the rectangle's centre, pixels.
    angle_rad
        Closing direction (the opening edge v1->v2) in image axes, wrapped to (-pi/2, pi/2]
        on construction.
    width_px
        The opening: distance between the plates, pixels (> 0).
    height_px
        The plate (jaw) length, pixels (> 0).
    """

    centre_px: NDArray[np.float64]
    angle_rad: float
    width_px: float
    height_px: float

    def __post_init__(self) -> None:
        centre = np.array(self.centre_px, dtype=np.float64)
        if centre.shape != (2,) or not np.all(np.isfinite(centre)):
            raise InputError(f"expected centre_px as 2 finite numbers, got {self.centre_px!r}")
        for name in ("angle_rad", "width_px", "height_px"):
            if not math.isfinite(getattr(self, name)):
                raise InputError(f"expected a finite {name}, got {getattr(self, name)!r}")
        if not (self.width_px > 0 and self.height_px > 0):
            raise InputError(f"expected positive width_px and height_px, got {self.width_px} and {self.height_px}")
        centre.setflags(write=False)
        object.__setattr__(self, "centre_px", centre)
        object.__setattr__(self, "angle_rad", wrap_angle_rad(self.angle_rad))
        object.__setattr__(self, "width_px", float(self.width_px))
        object.__setattr__(self, "height_px", float(self.height_px))

    @classmethod
    def from_corners(cls, corners_px: ArrayLike) -> GraspRectangle:
        """From four (x, y) vertices in the data set's order (a row of ``cpos.txt`` /
        ``cneg.txt``, or :attr:`affordgrasp.datasets.cornell.LabelledRectangle.vertices_px`).

        The centre is the vertices' mean; a labelled quadrilateral that is not quite a
        rectangle is read by its edges v0->v1 and v1->v2.
        """
        corners = np.asarray(corners_px, dtype=np.float64)
        if corners.shape != (4, 2) or not np.all(np.isfinite(corners)):
            raise InputError(f"expected (4, 2) finite corner pixels, got shape {corners.shape}")
        plate, opening = corners[1] - corners[0], corners[2] - corners[1]
        return cls(corners.mean(axis=0), math.atan2(opening[1], opening[0]),
                   float(np.hypot(*opening)), float(np.hypot(*plate)))

    def corners(self) -> NDArray[np.float64]:
        """(4, 2) float vertices v0..v3 in the data set's order (counter-clockwise on screen)."""
        closing = np.array([math.cos(self.angle_rad), math.sin(self.angle_rad)])
        plate = np.array([-closing[1], closing[0]])
        half_w, half_h = 0.5 * self.width_px * closing, 0.5 * self.height_px * plate
        c = self.centre_px
        return np.array([c - half_w - half_h, c - half_w + half_h, c + half_w + half_h, c + half_w - half_h])

    @property
    def area_px2(self) -> float:
        return self.width_px * self.height_px

    def __repr__(self) -> str:
        x, y = self.centre_px
        return (f"GraspRectangle(centre_px=({x:.2f}, {y:.2f}), angle_rad={self.angle_rad:.4f}, "
                f"width_px={self.width_px:.2f}, height_px={self.height_px:.2f})")


# ------------------------------------------------------------------------------------- overlap

def _signed_area(polygon: NDArray[np.float64]) -> float:
    """Shoelace area, positive for counter-clockwise vertices in x-right, y-up axes."""
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _clip_convex(subject: NDArray[np.float64], clip: NDArray[np.float64]) -> NDArray[np.float64]:
    """Sutherland-Hodgman: the part of convex ``subject`` inside convex ``clip`` (both
    counter-clockwise, as the shoelace formula counts it)."""
    out = subject
    for a, b in zip(clip, np.roll(clip, -1, axis=0)):
        if len(out) == 0:
            break
        edge = b - a
        side = edge[0] * (out[:, 1] - a[1]) - edge[1] * (out[:, 0] - a[0])  # >= 0: left of a->b, inside
        side_next = np.roll(side, -1)
        crossing = side * side_next < 0.0
        t = np.where(crossing, side / np.where(crossing, side - side_next, 1.0), 0.0)
        cut = out + t[:, None] * (np.roll(out, -1, axis=0) - out)
        # each vertex contributes itself if inside, then the edge's crossing point if any
        keep = np.stack([side >= 0.0, crossing], axis=1)
        out = np.stack([out, cut], axis=1)[keep]
    return out


def _counter_clockwise(polygon: NDArray[np.float64]) -> NDArray[np.float64]:
    return polygon if _signed_area(polygon) >= 0.0 else polygon[::-1]


def rectangle_iou(a: GraspRectangle, b: GraspRectangle) -> float:
    """Intersection over union of two rectangles' areas, in [0, 1] (exact polygon clipping)."""
    pa, pb = _counter_clockwise(a.corners()), _counter_clockwise(b.corners())
    inter = _clip_convex(pa, pb)
    inter_area = abs(_signed_area(inter)) if len(inter) >= 3 else 0.0
    union = a.area_px2 + b.area_px2 - inter_area
    return float(min(max(inter_area / union, 0.0), 1.0))
