"""``moveit_msgs/Grasp`` for rosbags: the message definitions, and typestores that know them.

rosbags ships the ROS 1 Noetic and ROS 2 Humble message types of the ROS core, which include
``trajectory_msgs/JointTrajectory`` and ``geometry_msgs/Vector3Stamped`` but not MoveIt's
messages. :func:`register_moveit_types` adds ``moveit_msgs/msg/GripperTranslation`` and
``moveit_msgs/msg/Grasp`` (same fields in ROS 1 and ROS 2) to a typestore, so bags holding
them can be written and read back without a ROS installation::

    from rosbags.highlevel import AnyReader
    with AnyReader([path], default_typestore=moveit_typestore(2)) as reader: ...

ROS 1 bags carry each connection's definition, so any reader decodes them; ROS 2 bags in
sqlite3 storage do not, and a reader needs a typestore such as :func:`moveit_typestore`.
"""

from __future__ import annotations

from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from affordgrasp.errors import InputError

__all__ = ["GRASP_TYPE", "GRIPPER_TRANSLATION_TYPE", "MOVEIT_GRASPS_TOPIC", "moveit_typestore", "register_moveit_types"]

GRASP_TYPE = "moveit_msgs/msg/Grasp"
GRIPPER_TRANSLATION_TYPE = "moveit_msgs/msg/GripperTranslation"
#: Topic of the grasps in result bags (:func:`affordgrasp.ros.bags.write_result_bag` with ``moveit``).
MOVEIT_GRASPS_TOPIC = "/affordgrasp/moveit_grasps"

# The fields of moveit_msgs' GripperTranslation.msg and Grasp.msg, in their order and types.
_GRIPPER_TRANSLATION_MSG = """\
geometry_msgs/Vector3Stamped direction
float32 desired_distance
float32 min_distance
"""
_GRASP_MSG = """\
string id
trajectory_msgs/JointTrajectory pre_grasp_posture
trajectory_msgs/JointTrajectory grasp_posture
geometry_msgs/PoseStamped grasp_pose
float64 grasp_quality
moveit_msgs/GripperTranslation pre_grasp_approach
moveit_msgs/GripperTranslation post_grasp_retreat
moveit_msgs/GripperTranslation post_place_retreat
float32 max_contact_force
string[] allowed_touch_objects
"""


def register_moveit_types(typestore: Any) -> Any:
    """Add ``moveit_msgs/msg/GripperTranslation`` and ``moveit_msgs/msg/Grasp`` to a rosbags
    typestore (one of ``rosbags.typesys.get_typestore``); return it. Registering twice is harmless."""
    types = {}
    types.update(get_types_from_msg(_GRIPPER_TRANSLATION_MSG, GRIPPER_TRANSLATION_TYPE))
    types.update(get_types_from_msg(_GRASP_MSG, GRASP_TYPE))
    typestore.register(types)
    return typestore


def moveit_typestore(ros_version: int) -> Any:
    """A fresh typestore of ROS 1 Noetic (``ros_version`` 1) or ROS 2 Humble (2) with the MoveIt
    grasp types registered."""
    if ros_version not in (1, 2) or isinstance(ros_version, bool):
        raise InputError(f"expected ros_version 1 or 2, got {ros_version!r}")
    return register_moveit_types(get_typestore(Stores.ROS1_NOETIC if ros_version == 1 else Stores.ROS2_HUMBLE))
