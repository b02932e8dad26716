"""How deep the TCP of :mod:`affordgrasp.geometry.poses` goes, and whether the hand gets there.

Both work on r poses with 3 closing choices each, given the object's points in each choice's
hand frame measured from the contact (``local_x``, ``local_y``, ``local_z``: (r, 3, n) metres,
z along the approach), and follow the rules of the poses module's docstring.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from affordgrasp.geometry.hand import HandProfile
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.geometry.superquadric import Superquadric

if TYPE_CHECKING:  # the options live with the poses, which import this module
    from affordgrasp.geometry.poses import PoseOptions

__all__ = ["hand_clear", "tcp_depths"]


def _solid_points(hand: HandProfile) -> NDArray[np.float64]:
    """(m, 3) hand frame: the corners of the hand's solid parts at full opening, or its palm
    centre and fingertip when the profile states no boxes."""
    boxes = hand.solid_boxes(hand.max_opening_m)
    if len(boxes) == 0:
        return np.array([[0.0, 0.0, 0.0], [0.0, 0.0, hand.finger_depth_m]])
    corner = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    return np.concatenate([np.where(corner == 0, box[0], box[1]) for box in boxes])


def _heights(hand: HandProfile, directions: NDArray[np.float64], sides: NDArray[np.float64],
             approach: NDArray[np.float64], contacts: NDArray[np.float64], support_plane: SupportPlane,
             up: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(base, rate)``: the solid points' heights above the support, (r, 3, m), with the TCP
    on the contact (depth 0), and how fast they change per metre of depth, (r, 1, 1)."""
    solid = _solid_points(hand)
    rate = (approach @ up)[:, None, None]
    base = (support_plane.signed_distance(contacts)[:, None, None]
            + solid[:, 0] * (directions @ up)[:, :, None] + solid[:, 1] * (sides @ up)[:, :, None]
            + (solid[:, 2] - hand.grasp_depth_m) * rate)
    return base, rate


def tcp_depths(superquadric: Superquadric, hand: HandProfile, contacts: NDArray[np.float64],
               approach: NDArray[np.float64], directions: NDArray[np.float64], sides: NDArray[np.float64],
               local_x: NDArray[np.float64], local_y: NDArray[np.float64], local_z: NDArray[np.float64],
               support_plane: SupportPlane | None, up: NDArray[np.float64] | None,
               options: PoseOptions) -> NDArray[np.float64]:
    """(r, 3) metres: how deep the TCP goes past the contact along the approach, for each
    closing choice (the rule of the poses module's docstring)."""
    target = np.einsum("rc,rc->r", superquadric.translation - contacts, approach)[:, None]
    margin = options.collision_margin_m
    if hand.body_box_m is None:
        limit = np.full(directions.shape[:2], hand.grasp_depth_m - options.palm_clearance_m)
    else:
        low, high = hand.body_box_m
        under = ((local_x >= low[0] - margin) & (local_x <= high[0] + margin)
                 & (local_y >= low[1] - margin) & (local_y <= high[1] + margin))
        nearest = np.min(np.where(under, local_z, np.inf), axis=2)
        limit = nearest + hand.grasp_depth_m - high[2] - options.palm_clearance_m
        limit = np.where(np.isfinite(limit), limit, np.inf)
    if support_plane is not None and up is not None:
        base, rate = _heights(hand, directions, sides, approach, contacts, support_plane, up)
        sinking = rate < -1e-12  # going deeper lowers the hand
        room = np.min(base - options.support_clearance_m, axis=2) / np.where(sinking[:, :, 0], -rate[:, :, 0], 1.0)
        limit = np.minimum(limit, np.where(sinking[:, :, 0], room, np.inf))
    shallowest = min(options.min_grip_m - (hand.finger_depth_m - hand.grasp_depth_m), 0.0)
    # Room to go in: towards the centre, no further than the limit. No room: back off the surface.
    return np.where(limit >= 0.0, np.clip(target, 0.0, np.maximum(limit, 0.0)), np.maximum(limit, shallowest))


def hand_clear(hand: HandProfile, depth: NDArray[np.float64], directions: NDArray[np.float64],
               sides: NDArray[np.float64], approach: NDArray[np.float64], contacts: NDArray[np.float64],
               local_x: NDArray[np.float64], local_y: NDArray[np.float64], local_z: NDArray[np.float64],
               support_plane: SupportPlane | None, up: NDArray[np.float64] | None,
               options: PoseOptions) -> NDArray[np.bool_]:
    """(r, 3) bool: the hand at ``depth`` and on its approach from the pre-grasp pose holds no
    object point in its (grown) boxes and stays above the support by its clearance."""
    clear = np.ones(depth.shape, dtype=bool)
    margin = options.collision_margin_m
    hand_z = local_z + (hand.grasp_depth_m - depth)[:, :, None]  # the cloud's z in each hand frame
    for low, high in hand.solid_boxes(hand.max_opening_m):
        inside = ((local_x >= low[0] - margin) & (local_x <= high[0] + margin)
                  & (local_y >= low[1] - margin) & (local_y <= high[1] + margin)
                  & (hand_z >= low[2] - options.pregrasp_m - margin) & (hand_z <= high[2] + margin))
        clear &= ~inside.any(axis=2)
    if support_plane is not None and up is not None:
        base, rate = _heights(hand, directions, sides, approach, contacts, support_plane, up)
        at_grasp = base + depth[:, :, None] * rate
        lowest = np.minimum(at_grasp, at_grasp - options.pregrasp_m * rate).min(axis=2)
        clear &= lowest >= options.support_clearance_m - 1e-9
    return clear
