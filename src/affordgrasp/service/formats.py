"""Grasps in the formats robot stacks take (:mod:`affordgrasp.ros.grasp_formats`), as the
service answers them.

With ``format=json`` (or none) ``/v1/predict`` answers the prediction's own JSON. With another
format it answers ``{"format": "affordgrasp-grasps", "version", "grasp_format", "name",
"frame_id", "columns", "grasps"}``: ``grasps`` a list of ``moveit_msgs/Grasp`` dicts
(``moveit``), graspnetAPI's 17-number rows (``graspnet``, ``columns`` naming them), or 4x4
hand-to-cloud transforms (``transforms``), best first.
"""

from __future__ import annotations

from typing import Any

__all__ = ["GRASPS_FORMAT", "GRASPS_VERSION", "grasp_format_names", "grasps_payload"]

GRASPS_FORMAT = "affordgrasp-grasps"
GRASPS_VERSION = 1


def grasp_format_names() -> tuple[str, ...]:
    """The names ``format`` accepts."""
    from affordgrasp.ros.grasp_formats import GraspFormat

    return tuple(f.value for f in GraspFormat)


def grasps_payload(result: Any, fmt: str | None, *, hand: Any) -> dict[str, Any]:
    """The answer of ``/v1/predict`` for ``result`` in grasp format ``fmt`` (None: the prediction)."""
    if fmt is None or fmt == "json":
        return result.to_dict()
    from affordgrasp.ros.grasp_formats import GRASPNET_COLUMNS, export_grasps

    return {
        "format": GRASPS_FORMAT,
        "version": GRASPS_VERSION,
        "grasp_format": fmt,
        "name": result.name,
        "frame_id": result.frame_id,
        "columns": list(GRASPNET_COLUMNS) if fmt == "graspnet" else None,
        "grasps": export_grasps(result, fmt, hand=hand),
    }
