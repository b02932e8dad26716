"""Reading ROS 1 and ROS 2 bags: ``sensor_msgs/PointCloud2`` messages as arrays, each with the
``sensor_msgs/Image`` nearest it in time (the reading half of :mod:`affordgrasp.ros.bags`)."""

from __future__ import annotations

import bisect
import contextlib
import logging
import os
import sqlite3
import struct
from collections.abc import Iterator, Mapping
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Reader1Error
from rosbags.rosbag2 import ReaderError as Reader2Error
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, TypesysError, get_typestore

from affordgrasp.errors import CloudFormatError, InputError
from affordgrasp.ros._bag_check import check_bag1, check_mcap

__all__ = ["BagObservation", "BagReadResult", "IMAGE_ENCODINGS", "SkippedMessage", "describe_error", "read_bag"]

logger = logging.getLogger(__name__)

#: ``sensor_msgs/Image`` encodings read: channels per pixel and which of them are red, green, blue.
IMAGE_ENCODINGS: Mapping[str, tuple[int, tuple[int, int, int]]] = MappingProxyType({
    "rgb8": (3, (0, 1, 2)), "bgr8": (3, (2, 1, 0)), "rgba8": (4, (0, 1, 2)), "bgra8": (4, (2, 1, 0)),
    "mono8": (1, (0, 0, 0)),
})

_CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
_IMAGE_TYPE = "sensor_msgs/msg/Image"
# sensor_msgs/PointField datatype codes: name and numpy type.
_FIELD_TYPES = MappingProxyType({1: ("INT8", "i1"), 2: ("UINT8", "u1"), 3: ("INT16", "i2"), 4: ("UINT16", "u2"),
                                 5: ("INT32", "i4"), 6: ("UINT32", "u4"), 7: ("FLOAT32", "f4"), 8: ("FLOAT64", "f8")})
_COORDINATE_TYPES = (7, 8)
# PCL packs colors as 0x00RRGGBB (rgb) or 0xAARRGGBB (rgba) in a float32 or uint32.
_COLOR_FIELDS = ("rgb", "rgba")
_COLOR_TYPES = (6, 7)
_NS_PER_S = 1_000_000_000
try:  # the SQLite binding of rosbags' ROS 2 reader (the standard sqlite3 module in older releases)
    from apsw import Error as _SQLiteError
except ImportError:
    _SQLiteError = sqlite3.Error
try:  # what rosbags expands zstd-compressed ROS 2 bag files and messages with
    from compression.zstd import ZstdError as _ZstdError
except ImportError:
    from backports.zstd import ZstdError as _ZstdError
# What rosbags raises on a damaged bag or message.
_READ_ERRORS = (AnyReaderError, Reader1Error, Reader2Error, SerdeError, TypesysError, _SQLiteError, sqlite3.Error,
                _ZstdError, OSError, ValueError, KeyError, IndexError, struct.error, EOFError, OverflowError,
                AssertionError)  # rosbags asserts on damaged bags


@dataclass(frozen=True, eq=False)
class BagObservation:
    """One decoded cloud message, with the image nearest it in time.

    Attributes
    ----------
    index
        Position of the message on the cloud topic, from 0 (skipped messages count too).
    stamp_ns
        ``header.stamp`` of the message, integer nanoseconds.
    frame_id
        ``header.frame_id``: the frame of ``points_m``, and of the poses predicted from them.
    points_m
        (n, 3) float64, metres, frame ``frame_id``: the finite points, in the message's order
        (row by row for an organised cloud); points with a NaN or infinite coordinate dropped.
    colors_rgb
        (n, 3) uint8 colors of those points (from an ``rgb`` or ``rgba`` field), or None.
    image
        (h, w, 3) uint8 RGB: the image message whose stamp is nearest ``stamp_ns`` (within the
        allowed lag), or None when there is none or no image topic was named.
    image_stamp_ns
        ``header.stamp`` of that image, or None.
    log_time_ns
        When the bag recorded the message, integer nanoseconds.
    """

    index: int
    stamp_ns: int
    frame_id: str
    points_m: NDArray[np.float64]
    colors_rgb: NDArray[np.uint8] | None
    image: NDArray[np.uint8] | None
    image_stamp_ns: int | None
    log_time_ns: int

    def __post_init__(self) -> None:
        for array in (self.points_m, self.colors_rgb, self.image):
            if array is not None:
                array.setflags(write=False)


@dataclass(frozen=True)
class SkippedMessage:
    """A message that could not be decoded.

    ``index`` is its position on ``topic`` from 0; ``stamp_ns`` its header stamp, or None when
    not even the header could be read; ``reason`` says what was wrong.
    """

    topic: str
    index: int
    log_time_ns: int
    stamp_ns: int | None
    reason: str


class _Undecodable(Exception):
    """A message's content does not describe a cloud or image (internal, becomes a skip)."""


class BagReadResult:
    """The cloud messages of one topic of a bag, decoded one at a time while iterated.

    Iterating yields a :class:`BagObservation` per decodable message, in recording order; the
    bag is opened for each iteration, so a long bag is never held in memory. ``skipped`` lists
    the image messages that could not be decoded (known from the start) followed by the cloud
    messages of the latest iteration that could not.

    Attributes
    ----------
    path
        The bag.
    cloud_topic, image_topic
        The topics read (``image_topic`` None when none was named).
    ros_version
        1 or 2.
    messages
        Number of messages on the cloud topic.
    images
        Number of decodable image messages.
    skipped
        :class:`SkippedMessage` entries, see above.
    """

    def __init__(self, path: Path, cloud_topic: str, image_topic: str | None, ros_version: int, messages: int,
                 image_stamps_ns: list[tuple[int, int]], image_skips: list[SkippedMessage], max_lag_ns: int,
                 checked: _Checked) -> None:
        self.path = path
        self.cloud_topic = cloud_topic
        self.image_topic = image_topic
        self.ros_version = ros_version
        self.messages = messages
        self.images = len(image_stamps_ns)
        self.skipped: list[SkippedMessage] = list(image_skips)
        self._image_skips = tuple(image_skips)
        ordered = sorted(image_stamps_ns)
        self._image_stamps = [stamp for stamp, _ in ordered]
        self._image_ordinals = [ordinal for _, ordinal in ordered]
        self._max_lag_ns = max_lag_ns
        self._checked = checked

    def __repr__(self) -> str:
        return (f"BagReadResult({str(self.path)!r}, cloud_topic={self.cloud_topic!r}, "
                f"image_topic={self.image_topic!r}, messages={self.messages})")

    def _nearest_image(self, stamp_ns: int) -> tuple[int, int] | None:
        """(ordinal, stamp) of the image stamped nearest ``stamp_ns`` within the lag (earlier on a tie)."""
        stamps = self._image_stamps
        at = bisect.bisect_left(stamps, stamp_ns)
        best = min((k for k in (at - 1, at) if 0 <= k < len(stamps)), key=lambda k: abs(stamps[k] - stamp_ns),
                   default=None)
        if best is None or abs(stamps[best] - stamp_ns) > self._max_lag_ns:
            return None
        return self._image_ordinals[best], stamps[best]

    def __iter__(self) -> Iterator[BagObservation]:
        self.skipped[:] = self._image_skips
        with ExitStack() as stack:
            reader = stack.enter_context(_open(self.path, self._checked))
            clouds = _connections(reader, self.cloud_topic, _CLOUD_TYPE, self.path)
            images = None if not self._image_stamps else _ImageCursor(self.path, self.image_topic, stack,
                                                                      self._checked)
            for index, (connection, log_time_ns, raw) in enumerate(_messages(reader, clouds, self.path)):
                stamp_ns = None
                try:
                    message = _deserialize(reader, raw, connection.msgtype)
                    stamp_ns = _stamp_ns(message.header.stamp)
                    points, colors = _cloud_arrays(message)
                except _Undecodable as exc:
                    self.skipped.append(SkippedMessage(self.cloud_topic, index, log_time_ns, stamp_ns, str(exc)))
                    logger.debug("skipped %s message %d: %s", self.cloud_topic, index, exc)
                    continue
                match = None if images is None else self._nearest_image(stamp_ns)
                yield BagObservation(
                    index=index, stamp_ns=stamp_ns, frame_id=str(message.header.frame_id), points_m=points,
                    colors_rgb=colors, image=None if match is None else images.image(match[0]),
                    image_stamp_ns=None if match is None else match[1], log_time_ns=log_time_ns)


class _ImageCursor:
    """The image messages of one topic by position, read forwards through a second reader.

    Clouds usually ask for images in recording order, so each image is read once; asking for an
    earlier one than the last read starts the stream again.
    """

    def __init__(self, path: Path, topic: str, stack: ExitStack, checked: _Checked) -> None:
        self._path = path
        self._reader = stack.enter_context(_open(path, checked))
        self._connections = _connections(self._reader, topic, _IMAGE_TYPE, path)
        self._stream: Iterator[tuple[Any, int, bytes]] | None = None
        self._position = -1
        self._last: tuple[int, NDArray[np.uint8] | None] = (-1, None)

    def image(self, ordinal: int) -> NDArray[np.uint8]:
        if ordinal == self._last[0]:
            return self._last[1]
        if self._stream is None or ordinal < self._position:
            self._stream = _messages(self._reader, self._connections, self._path)
            self._position = -1
        while self._position < ordinal:
            connection, _, raw = next(self._stream)
            self._position += 1
        image = _image_rgb(_deserialize(self._reader, raw, connection.msgtype))
        image.setflags(write=False)
        self._last = (ordinal, image)
        return image


# (file, device, inode, size, modification time ns) of each file a bag's pre-check read.
_Checked = tuple[tuple[str, int, int, int, int], ...]


def _checked_files(path: Path) -> list[tuple[Path, Any]]:
    """The files of a bag that have a pre-check, each with its check."""
    if path.suffix == ".bag" and path.is_file():  # what AnyReader reads as ROS 1
        return [(path, check_bag1)]
    # rosbags opens the storage files a ROS 2 bag's metadata names, as the plugin it names, so
    # every file of the directory is checked that opens with the MCAP magic, whatever its name.
    storages = [path] if path.is_file() else sorted(p for p in path.iterdir() if p.is_file()) if path.is_dir() else []
    return [(storage, check_mcap) for storage in storages if storage.name != "metadata.yaml"]


def _signature(files: list[tuple[Path, Any]]) -> _Checked:
    stats = [(str(file), os.stat(file)) for file, _ in files]
    return tuple((name, st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns) for name, st in stats)


@contextlib.contextmanager
def _open(path: Path, checked: _Checked | None = None) -> Iterator[AnyReader]:
    """The bag open for reading, or CloudFormatError naming it.

    The pre-checks run unless ``checked`` is the signature of the files they passed and the
    files are unchanged since: one read of a bag checks it once, however often it is reopened
    (expanding a bz2 chunk costs as much as reading it).
    """
    if checked is None or _signature_or_none(path) != checked:
        _check(path)
    default = get_typestore(Stores.ROS2_HUMBLE)  # for ROS 2 storage files without type definitions
    try:
        reader = AnyReader([path], default_typestore=default)
        reader.open()
    except _READ_ERRORS as exc:
        raise CloudFormatError(f"{path}: expected a readable ROS 1 or ROS 2 bag, got {describe_error(exc)}") from None
    try:
        yield reader
    finally:
        reader.close()


def _check(path: Path) -> _Checked:
    """Run the pre-checks of a bag's files; their signature from before the checks."""
    files = _checked_files(path)
    try:
        signature = _signature(files)
    except OSError as exc:
        raise CloudFormatError(f"{path}: expected a readable bag, got {describe_error(exc)}") from None
    for file, check in files:
        check(file)
    return signature


def _signature_or_none(path: Path) -> _Checked | None:
    try:
        return _signature(_checked_files(path))
    except OSError:
        return None


def describe_error(exc: BaseException) -> str:
    """``"TypeName: message"`` of an exception (its type name alone when the message is empty)."""
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _connections(reader: AnyReader, topic: str, msgtype: str, path: Path) -> list[Any]:
    connections = [c for c in reader.connections if c.topic == topic]
    if not connections:
        available = ", ".join(f"{name} ({info.msgtype})" for name, info in sorted(reader.topics.items())) or "none"
        raise CloudFormatError(f"{path}: expected topic {topic!r}, got only topics {available}")
    wrong = sorted({c.msgtype for c in connections} - {msgtype})
    if wrong:
        raise CloudFormatError(f"{path}: expected topic {topic} of type {msgtype}, got {', '.join(wrong)}")
    return connections


def _messages(reader: AnyReader, connections: list[Any], path: Path) -> Iterator[tuple[Any, int, bytes]]:
    """(connection, log time ns, raw bytes) in recording order; a damaged bag is a CloudFormatError."""
    stream = reader.messages(connections=connections)
    while True:
        try:
            item = next(stream)
        except StopIteration:
            return
        except _READ_ERRORS as exc:
            raise CloudFormatError(f"{path}: damaged bag: {describe_error(exc)}") from None
        yield item


# The fields read of each message type; a bag's own (damaged) type definition may lack some.
_MESSAGE_FIELDS = MappingProxyType({
    _CLOUD_TYPE: ("height", "width", "fields", "is_bigendian", "point_step", "row_step", "data"),
    _IMAGE_TYPE: ("height", "width", "encoding", "step", "data"),
})
_POINT_FIELD_FIELDS = ("name", "offset", "datatype", "count")


def _deserialize(reader: AnyReader, raw: bytes, msgtype: str) -> Any:
    try:
        message = reader.deserialize(raw, msgtype)
    except _READ_ERRORS as exc:
        raise _Undecodable(f"expected a serialised {msgtype}, got {len(raw)} bytes that are not one "
                           f"({describe_error(exc)})") from None
    header = getattr(message, "header", None)
    stamp = getattr(header, "stamp", None)
    missing = [name for name in _MESSAGE_FIELDS.get(msgtype, ()) if not hasattr(message, name)]
    missing += [f"header.{name}" for name in ("stamp", "frame_id") if not hasattr(header, name)]
    missing += [f"header.stamp.{name}" for name in ("sec", "nanosec") if stamp is not None and not hasattr(stamp, name)]
    for field in getattr(message, "fields", ()) if msgtype == _CLOUD_TYPE else ():
        missing += [f"fields[].{name}" for name in _POINT_FIELD_FIELDS if not hasattr(field, name)]
    if missing:
        raise _Undecodable(f"expected a {msgtype} with the standard fields, got one without "
                           f"{', '.join(sorted(set(missing)))}")
    return message


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * _NS_PER_S + int(stamp.nanosec)


def _cloud_arrays(message: Any) -> tuple[NDArray[np.float64], NDArray[np.uint8] | None]:
    """The finite points of a PointCloud2 and their colors; _Undecodable on a bad layout."""
    fields: dict[str, Any] = {}
    for field in message.fields:
        if field.name in fields:
            raise _Undecodable(f"expected distinct field names, got {field.name!r} twice")
        fields[field.name] = field
    absent = [axis for axis in "xyz" if axis not in fields]
    if absent:
        raise _Undecodable(f"expected fields x, y and z, got {', '.join(fields) or 'no fields'}")
    height, width = int(message.height), int(message.width)
    point_step, row_step = int(message.point_step), int(message.row_step)
    color = next((name for name in _COLOR_FIELDS if name in fields), None)
    used = [(axis, _COORDINATE_TYPES) for axis in "xyz"] + ([] if color is None else [(color, _COLOR_TYPES)])
    names, formats, offsets = [], [], []
    order = ">" if message.is_bigendian else "<"
    spans: list[tuple[int, int, str]] = []
    for name, allowed in used:
        field = fields[name]
        kind = _FIELD_TYPES.get(int(field.datatype))
        if int(field.datatype) not in allowed:
            expected = " or ".join(_FIELD_TYPES[t][0] for t in allowed)
            raise _Undecodable(f"expected field {name} as {expected}, got "
                               f"{kind[0] if kind else f'datatype {field.datatype}'}")
        if int(field.count) != 1:
            raise _Undecodable(f"expected field {name} with count 1, got {field.count}")
        size = np.dtype(kind[1]).itemsize
        start = int(field.offset)
        if start < 0 or start + size > point_step:
            raise _Undecodable(f"expected field {name} ({size} bytes at offset {start}) within point_step "
                               f"{point_step}, got it outside")
        spans.append((start, start + size, name))
        names.append(name)
        # Colors are read as the bits they are packed in, whatever the declared type.
        formats.append(order + ("u4" if name == color else kind[1]))
        offsets.append(start)
    spans.sort()
    for (_, end, first), (start, _, second) in zip(spans, spans[1:]):
        if start < end:
            raise _Undecodable(f"expected fields {first} and {second} not to overlap, got them overlapping")
    if row_step < width * point_step:
        raise _Undecodable(f"expected row_step >= width x point_step = {width * point_step}, got {row_step}")
    data = np.ascontiguousarray(message.data, dtype=np.uint8).reshape(-1)
    if data.size < height * row_step:
        raise _Undecodable(f"expected {height * row_step} bytes of data (row_step x height), "
                           f"got {data.size}: truncated")
    layout = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})
    records = np.ndarray(shape=(height, width), dtype=layout, buffer=data, strides=(row_step, point_step)).reshape(-1)
    with np.errstate(invalid="ignore"):  # a signalling NaN warns when widened; it is dropped below anyway
        points = np.column_stack([records[axis].astype(np.float64) for axis in "xyz"])
    finite = np.isfinite(points).all(axis=1)
    colors = None
    if color is not None:
        packed = records[color][finite].astype(np.uint32)
        colors = np.column_stack([(packed >> shift) & 0xFF for shift in (16, 8, 0)]).astype(np.uint8)
    return points[finite], colors


def _image_layout(message: Any) -> tuple[int, tuple[int, int, int]]:
    """Channels and RGB channel order of a decodable Image; _Undecodable otherwise."""
    encoding = str(message.encoding)
    if encoding not in IMAGE_ENCODINGS:
        raise _Undecodable(f"expected an image encoding among {', '.join(IMAGE_ENCODINGS)}, got {encoding!r}")
    channels, order = IMAGE_ENCODINGS[encoding]
    height, width, step = int(message.height), int(message.width), int(message.step)
    if height == 0 or width == 0:
        raise _Undecodable(f"expected a non-empty image, got {height} x {width} pixels")
    if step < width * channels:
        raise _Undecodable(f"expected step >= width x {channels} = {width * channels} bytes, got {step}")
    size = np.asarray(message.data).size
    if size < height * step:
        raise _Undecodable(f"expected {height * step} bytes of data (step x height), got {size}: truncated")
    return channels, order


def _image_rgb(message: Any) -> NDArray[np.uint8]:
    """(h, w, 3) uint8 RGB copy of a decodable Image."""
    channels, order = _image_layout(message)
    data = np.ascontiguousarray(message.data, dtype=np.uint8).reshape(-1)
    pixels = np.ndarray(shape=(int(message.height), int(message.width), channels), dtype=np.uint8, buffer=data,
                        strides=(int(message.step), channels, 1))
    return np.ascontiguousarray(pixels[:, :, list(order)])


def read_bag(path: str | os.PathLike[str], *, cloud_topic: str, image_topic: str | None = None,
             max_image_lag_s: float = 0.1) -> BagReadResult:
    """Open a bag's cloud messages (and images) for reading.

    Parameters
    ----------
    path
        A ROS 1 ``.bag`` file, or a ROS 2 bag directory or one of its ``.db3`` / ``.mcap`` files.
    cloud_topic
        Topic of ``sensor_msgs/PointCloud2`` messages. Each field ``x``, ``y``, ``z`` must be
        FLOAT32 or FLOAT64; organised (height > 1) and unorganised clouds, either byte order,
        padding within points and rows, and any further fields are read. Colors come from an
        ``rgb`` or ``rgba`` field (FLOAT32 or UINT32, packed ``0x00RRGGBB``).
    image_topic
        Topic of ``sensor_msgs/Image`` messages (encodings :data:`IMAGE_ENCODINGS`, turned to
        RGB; ``mono8`` grey in all three channels), or None.
    max_image_lag_s
        A cloud gets the image whose header stamp is nearest its own if they are at most this
        many seconds apart.

    Returns
    -------
    BagReadResult
        Iterable of :class:`BagObservation`; the image messages are checked here, the clouds as
        they are iterated.

    Raises
    ------
    CloudFormatError
        The bag is missing or cannot be read, or a topic is missing or of another type, or it is
        damaged: a length or position past its end, or a compressed chunk that does not expand
        to the size it states (at most :data:`~affordgrasp.ros._bag_check.MAX_CHUNK_BYTES`).
    InputError
        ``max_image_lag_s`` is negative or not finite.
    """
    if isinstance(max_image_lag_s, bool) or not (np.isfinite(max_image_lag_s) and max_image_lag_s >= 0):
        raise InputError(f"expected max_image_lag_s as a non-negative number of seconds, got {max_image_lag_s!r}")
    path = Path(path)
    if not path.exists():
        raise CloudFormatError(f"{path}: no such bag")
    stamps: list[tuple[int, int]] = []
    skips: list[SkippedMessage] = []
    checked = _check(path)
    with _open(path, checked) as reader:
        clouds = _connections(reader, cloud_topic, _CLOUD_TYPE, path)
        if image_topic is not None:
            images = _connections(reader, image_topic, _IMAGE_TYPE, path)
            for ordinal, (connection, log_time_ns, raw) in enumerate(_messages(reader, images, path)):
                stamp_ns = None
                try:
                    message = _deserialize(reader, raw, connection.msgtype)
                    stamp_ns = _stamp_ns(message.header.stamp)
                    _image_layout(message)
                except _Undecodable as exc:
                    skips.append(SkippedMessage(image_topic, ordinal, log_time_ns, stamp_ns, str(exc)))
                    continue
                stamps.append((stamp_ns, ordinal))
        ros_version = 2 if reader.is2 else 1
        messages = sum(int(c.msgcount) for c in clouds)
    return BagReadResult(path, cloud_topic, image_topic, ros_version, messages, stamps, skips,
                         round(max_image_lag_s * _NS_PER_S), checked)
