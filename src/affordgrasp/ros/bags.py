"""ROS bags in and out: point clouds (and camera images) in, grasp poses and RViz markers out.

:func:`read_bag` reads ``sensor_msgs/PointCloud2`` messages of one topic, and optionally the
``sensor_msgs/Image`` nearest each in time, from

* a ROS 1 bag: a ``.bag`` file;
* a ROS 2 bag: its directory (with ``metadata.yaml``), or a single ``.db3`` (sqlite3) or
  ``.mcap`` storage file of one.

Bags are read with rosbags (``rosbags.highlevel.AnyReader``), so no ROS installation is needed.
Clouds are taken as they are sent: coordinates in metres (REP 103) in the frame of the
message's ``header.frame_id``. A message that cannot be decoded is reported in
:attr:`BagReadResult.skipped` with its reason and the others are read on; a bag that cannot be
read, or that lacks a topic, raises :class:`~affordgrasp.errors.CloudFormatError`. Before
rosbags reads a ROS 1 bag or an MCAP file, its record lengths and positions are checked against
the file and each compressed chunk (bz2 or lz4 in ROS 1, zstd or lz4 in MCAP) is expanded in
pieces: one that states more than :data:`~affordgrasp.ros._bag_check.MAX_CHUNK_BYTES` (256 MiB)
or expands to anything but the size it states is refused, so a damaged or hostile bag never
makes the reader allocate what the file cannot justify. This costs one extra decompression pass
per :func:`read_bag` call over a compressed bag.

:func:`write_result_bag` writes, per input message, the grasp poses (``geometry_msgs/PoseStamped``
on :data:`GRASPS_TOPIC`) and the RViz markers (``visualization_msgs/MarkerArray`` on
:data:`MARKERS_TOPIC`) of :mod:`affordgrasp.ros.messages`, stamped and framed as the input message.
"""

from affordgrasp.ros._bag_reader import IMAGE_ENCODINGS, BagObservation, BagReadResult, SkippedMessage, read_bag
from affordgrasp.ros._bag_writer import GRASPS_TOPIC, MARKERS_TOPIC, write_result_bag

__all__ = ["BagObservation", "BagReadResult", "GRASPS_TOPIC", "IMAGE_ENCODINGS", "MARKERS_TOPIC",
           "SkippedMessage", "read_bag", "write_result_bag"]
