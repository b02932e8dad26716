"""Writing result bags: a bag's predictions as grasp poses and RViz markers, ROS 1 or ROS 2
(the writing half of :mod:`affordgrasp.ros.bags`)."""

from __future__ import annotations

import logging
import os
import secrets
import shutil
from collections.abc import Iterable, Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag1 import WriterError as Writer1Error
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.rosbag2 import WriterError as Writer2Error
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, TypesysError, get_typestore

from affordgrasp.errors import CloudFormatError, InputError
from affordgrasp.geometry.hand import HandProfile, load_hand
from affordgrasp.io.files import make_dirs
from affordgrasp.pipeline.result import PredictionResult
from affordgrasp.ros._bag_reader import BagObservation, describe_error
from affordgrasp.ros.grasp_formats import GraspExportOptions, GraspFormat, export_grasps
from affordgrasp.ros.messages import MarkerOptions, marker_array_dict, pose_stamped_dicts
from affordgrasp.ros.moveit_types import GRASP_TYPE, MOVEIT_GRASPS_TOPIC, register_moveit_types

__all__ = ["GRASPS_TOPIC", "MARKERS_TOPIC", "MOVEIT_GRASPS_TOPIC", "write_result_bag"]

logger = logging.getLogger(__name__)

#: Topic of the grasp poses written by :func:`write_result_bag`.
GRASPS_TOPIC = "/affordgrasp/grasps"
#: Topic of the RViz markers written by :func:`write_result_bag`.
MARKERS_TOPIC = "/affordgrasp/markers"

_POSE_TYPE = "geometry_msgs/msg/PoseStamped"
_MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"
# ROS 2 metadata version 8 rather than rosbags' latest, 9 (which changed how QoS profiles are
# written), so that ROS 2 tools predating version 9 read the bags too.
_ROS2_VERSION = 8
_STORAGES = MappingProxyType({"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP})


def _base_value(base: str, value: Any) -> Any:
    """A ROS base-type value (or its default, for None) as the Python type rosbags serialises."""
    if base == "string":
        return "" if value is None else str(value)
    if base == "bool":
        return bool(value)
    if base.startswith("float"):
        return 0.0 if value is None else float(value)
    return 0 if value is None else int(value)


def _numpy_type(base: str) -> Any:
    return {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "octet": np.uint8}.get(base, base)


def _field_value(typestore: Any, description: tuple[Any, Any], value: Any, missing: bool) -> Any:
    kind, detail = description
    if kind == Nodetype.NAME:
        return _to_message(typestore, detail, {} if missing else value)
    if kind == Nodetype.BASE:
        return _base_value(detail[0], None if missing else value)
    (element_kind, element), length = detail
    if element_kind == Nodetype.NAME:
        return [_to_message(typestore, element, item) for item in ([] if missing else value)]
    base = element[0]
    if base == "string":
        return [str(item) for item in ([""] * length if missing else value)]
    return np.asarray(np.zeros(length) if missing else value, dtype=_numpy_type(base))


def _to_message(typestore: Any, msgtype: str, value: Mapping[str, Any]) -> Any:
    """A typestore message object of ``msgtype`` from a dict with its field names.

    Fields the dict leaves out get ROS defaults (zero, empty, False), so one dict serves the
    ROS 1 and ROS 2 definitions alike (e.g. ROS 1's ``Header.seq``, ROS 2's marker textures).
    """
    _, fields = typestore.fielddefs[msgtype]
    known = {name for name, _ in fields}
    unknown = sorted(set(value) - known)
    if unknown:
        raise InputError(f"expected fields of {msgtype} ({', '.join(sorted(known))}), got {', '.join(unknown)}")
    return typestore.types[msgtype](**{name: _field_value(typestore, description, value.get(name), name not in value)
                                       for name, description in fields})


def _prepare_target(path: Path, ros_version: int) -> None:
    """Refuse a target the bag cannot replace, before any work is done."""
    if ros_version == 1:
        if path.suffix != ".bag":
            raise InputError(f"expected a ROS 1 bag path ending in .bag (how readers tell the versions apart), "
                             f"got {path.name}")
        if path.is_dir():
            raise InputError(f"expected {path} to be a file or absent for a ROS 1 bag, got a directory")
        return
    if path.suffix == ".bag":
        raise InputError(f"expected a ROS 2 bag directory not ending in .bag (readers take that for ROS 1), "
                         f"got {path.name}")
    if path.exists() and not (path.is_dir() and (path / "metadata.yaml").is_file()):
        raise InputError(f"expected {path} to be absent or a ROS 2 bag directory to replace, got something else")


def _replace(built: Path, path: Path, scratch: Path) -> None:
    """Move ``built`` to ``path``; an existing bag directory there is moved into ``scratch`` first."""
    if path.is_dir():  # a rename cannot replace a non-empty directory: swap, then discard the old one
        os.replace(path, scratch / "previous")
    os.replace(built, path)


def write_result_bag(path: str | os.PathLike[str], items: Iterable[tuple[BagObservation, PredictionResult]], *,
                     ros_version: Literal[1, 2], storage: Literal["sqlite3", "mcap"] = "sqlite3",
                     hand: HandProfile | str = "icub", marker_options: MarkerOptions = MarkerOptions(),
                     moveit: bool = False, grasp_options: GraspExportOptions = GraspExportOptions()) -> int:
    """Write the predictions of a bag's messages as a new bag; return the number of messages written for.

    Per item ``(observation, result)``, in the order given: every region's pose after the
    affordance constraint, best first, as ``geometry_msgs/msg/PoseStamped`` on
    :data:`GRASPS_TOPIC`, and one ``visualization_msgs/msg/MarkerArray`` on
    :data:`MARKERS_TOPIC` (see :func:`affordgrasp.ros.marker_array_dict`; ``hand`` is the
    profile the predictions were made with). With ``moveit``, also every region's
    ``moveit_msgs/msg/Grasp`` on :data:`MOVEIT_GRASPS_TOPIC`, best first (see
    :func:`affordgrasp.ros.grasp_formats.export_grasps`, with ``grasp_options``; read such bags
    with a typestore of :func:`affordgrasp.ros.moveit_types.moveit_typestore`). Headers carry the
    observation's stamp and frame;
    messages are recorded at the observation's log time, so the result plays in step with the
    input bag.

    ``items`` is consumed lazily (it may predict as it goes). The bag is written under a
    temporary name beside ``path`` and renamed into place when complete: readers see no half
    bag, and a failure leaves nothing behind. A ROS 1 bag is a ``.bag`` file (an existing file
    is replaced); a ROS 2 bag is a directory holding one ``storage`` file (``sqlite3`` or
    ``mcap``), and an existing ROS 2 bag there is replaced (by two renames, between which the
    path is briefly absent).

    Raises
    ------
    InputError
        Bad ``ros_version``, ``storage``, ``hand`` or target path.
    CloudFormatError
        The bag could not be written.
    """
    path = Path(path)
    if ros_version not in (1, 2) or isinstance(ros_version, bool):
        raise InputError(f"expected ros_version 1 or 2, got {ros_version!r}")
    if storage not in _STORAGES:
        raise InputError(f"expected storage among {', '.join(_STORAGES)}, got {storage!r}")
    _prepare_target(path, ros_version)
    profile = hand if isinstance(hand, HandProfile) else load_hand(hand)  # read once, not per message
    typestore = get_typestore(Stores.ROS1_NOETIC if ros_version == 1 else Stores.ROS2_HUMBLE)
    if moveit:
        register_moveit_types(typestore)
    serialize = typestore.serialize_ros1 if ros_version == 1 else typestore.serialize_cdr
    scratch = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    make_dirs(scratch, exist_ok=False)
    built = scratch / path.name
    written = 0
    try:
        writer = Writer1(built) if ros_version == 1 else Writer2(built, version=_ROS2_VERSION,
                                                               storage_plugin=_STORAGES[storage])
        with writer:
            grasps = writer.add_connection(GRASPS_TOPIC, _POSE_TYPE, typestore=typestore)
            markers = writer.add_connection(MARKERS_TOPIC, _MARKERS_TYPE, typestore=typestore)
            moveit_grasps = writer.add_connection(MOVEIT_GRASPS_TOPIC, GRASP_TYPE, typestore=typestore) if moveit else None
            for observation, result in items:
                for pose in pose_stamped_dicts(result, stamp_ns=observation.stamp_ns, frame_id=observation.frame_id):
                    writer.write(grasps, observation.log_time_ns,
                                 serialize(_to_message(typestore, _POSE_TYPE, pose), _POSE_TYPE))
                array = marker_array_dict(result, stamp_ns=observation.stamp_ns, frame_id=observation.frame_id,
                                          hand=profile, options=marker_options)
                writer.write(markers, observation.log_time_ns,
                             serialize(_to_message(typestore, _MARKERS_TYPE, array), _MARKERS_TYPE))
                if moveit_grasps is not None:
                    for grasp in export_grasps(result, GraspFormat.moveit, hand=profile, stamp_ns=observation.stamp_ns,
                                               frame_id=observation.frame_id, options=grasp_options):
                        writer.write(moveit_grasps, observation.log_time_ns,
                                     serialize(_to_message(typestore, GRASP_TYPE, grasp), GRASP_TYPE))
                written += 1
        _replace(built, path, scratch)
    except (OSError, Writer1Error, Writer2Error, SerdeError, TypesysError) as exc:
        raise CloudFormatError(f"{path}: cannot write the bag: {describe_error(exc)}") from None
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    logger.debug("wrote predictions of %d messages to %s", written, path)
    return written
