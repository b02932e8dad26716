"""ROS without ROS: messages as plain dicts, and ROS 1 / ROS 2 bags read and written through ``rosbags``."""

from affordgrasp.ros.bags import (
    GRASPS_TOPIC,
    IMAGE_ENCODINGS,
    MARKERS_TOPIC,
    BagObservation,
    BagReadResult,
    SkippedMessage,
    read_bag,
    write_result_bag,
)
from affordgrasp.ros.messages import MARKER_TYPES, MarkerOptions, marker_array_dict, pose_stamped_dicts, stamp_dict

__all__ = ["GRASPS_TOPIC", "IMAGE_ENCODINGS", "MARKERS_TOPIC", "MARKER_TYPES", "BagObservation", "BagReadResult",
           "MarkerOptions", "SkippedMessage", "marker_array_dict", "pose_stamped_dicts", "read_bag", "stamp_dict",
           "write_result_bag"]
