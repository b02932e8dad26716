"""The readers fuzzed, each with its valid seed files, its public loader and the check of a result.

A :class:`Target` makes the input of case ``k`` from a seed generator alone (:meth:`Target.case`),
writes it under a directory and calls the library's public loader on it. The contract: the
loader raises a subclass of :class:`~affordgrasp.errors.AffordGraspError` or returns a result
that :func:`check_result` accepts - arrays of the documented shapes and types, numbers finite
(point clouds keep the NaN and inf their files hold, as :func:`~affordgrasp.io.clouds.read_cloud`
documents, but no finite coordinate beyond its limit).
"""

from __future__ import annotations

import dataclasses
import functools
import io
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from tests.fuzz.mutator import mutate

__all__ = ["TARGETS", "Target", "check_result", "InvalidResult"]


class InvalidResult(AssertionError):
    """A loader returned a result that breaks the contract (NaN, wrong shape, absurd value)."""


# --------------------------------------------------------------------------- checks


def _check_value(value: Any, where: str, depth: int = 0) -> None:
    """Every number reachable from ``value`` is finite (walks dataclasses, mappings, sequences)."""
    if depth > 8:
        return
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "fc" and value.size and not np.all(np.isfinite(value)):
            raise InvalidResult(f"{where}: non-finite values in an array of shape {value.shape}")
        if value.dtype.kind == "O":
            for k, item in enumerate(value.ravel()[:1000]):
                _check_value(item, f"{where}[{k}]", depth + 1)
    elif isinstance(value, (float, np.floating)):
        if not math.isfinite(value):
            raise InvalidResult(f"{where}: {value}")
    elif isinstance(value, (str, bytes, int, bool, type(None), Path)):
        return
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        for field in dataclasses.fields(value):
            _check_value(getattr(value, field.name), f"{where}.{field.name}", depth + 1)
    elif isinstance(value, (Mapping, MappingProxyType)):
        for key, item in list(value.items())[:10_000]:
            _check_value(item, f"{where}[{key!r}]", depth + 1)
    elif isinstance(value, (tuple, list, set, frozenset)):
        for k, item in enumerate(list(value)[:10_000]):
            _check_value(item, f"{where}[{k}]", depth + 1)
    elif hasattr(value, "__dict__"):
        for name, item in vars(value).items():
            _check_value(item, f"{where}.{name}", depth + 1)


def _check_cloud(cloud: Any) -> None:
    from affordgrasp.io.clouds import MAX_COORDINATE_M, Cloud

    if not isinstance(cloud, Cloud):
        raise InvalidResult(f"expected a Cloud, got {type(cloud).__name__}")
    points = cloud.points_m
    if points.dtype != np.float64 or points.ndim != 2 or points.shape[1] != 3:
        raise InvalidResult(f"points of shape {points.shape} {points.dtype}")
    finite = np.isfinite(points)
    if np.any(np.abs(points[finite]) > MAX_COORDINATE_M):
        raise InvalidResult(f"coordinate {np.abs(points[finite]).max()} beyond {MAX_COORDINATE_M}")
    if cloud.colors_rgb is not None and (cloud.colors_rgb.dtype != np.uint8 or cloud.colors_rgb.shape != points.shape):
        raise InvalidResult(f"colors of shape {cloud.colors_rgb.shape} {cloud.colors_rgb.dtype}")
    if cloud.width * cloud.height != len(points):
        raise InvalidResult(f"layout {cloud.width} x {cloud.height} for {len(points)} points")
    if cloud.sensor2cloud is not None:
        pose = cloud.sensor2cloud
        if not np.all(np.isfinite(pose)) or not np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-6):
            raise InvalidResult(f"sensor2cloud is not a finite rigid transform: {pose.tolist()}")
        if np.any(np.abs(pose[:3, 3]) > MAX_COORDINATE_M):
            raise InvalidResult(f"viewpoint translation {pose[:3, 3].tolist()}")


def _check_image(array: Any) -> None:
    from affordgrasp.io.images import MAX_IMAGE_PIXELS

    if not isinstance(array, np.ndarray) or array.ndim not in (2, 3):
        raise InvalidResult(f"expected an (h, w[, c]) array, got {type(array).__name__}")
    if array.shape[0] * array.shape[1] > MAX_IMAGE_PIXELS:
        raise InvalidResult(f"image of shape {array.shape} beyond the pixel limit")
    _check_value(array, "pixels")


def check_result(target: str, result: Any) -> None:
    """Raise :class:`InvalidResult` if ``result`` of ``target``'s loader breaks the contract."""
    kind = TARGETS[target].kind
    if kind == "cloud":
        _check_cloud(result)
    elif kind == "image":
        for array in result:
            _check_image(array)
    elif kind == "cornell":
        dataset, loaded = result
        _check_value(dataset.samples, "samples")
        for item in loaded:
            _check_image(item) if isinstance(item, np.ndarray) else _check_cloud(item)
    elif kind == "bag":
        for observation in result:
            _check_value(observation, "observation")
    else:
        _check_value(result, kind)


# --------------------------------------------------------------------------- seeds


def _rng() -> np.random.Generator:
    return np.random.default_rng(20240601)


def _cloud_arrays(n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    rng = _rng()
    return rng.normal(scale=0.2, size=(n, 3)), rng.integers(0, 256, size=(n, 3), dtype=np.uint8)


def _written(suffix: str, encoding: str, colors: bool = True) -> bytes:
    import tempfile

    from affordgrasp.io.clouds import write_cloud

    points, rgb = _cloud_arrays()
    with tempfile.TemporaryDirectory() as scratch:
        path = write_cloud(Path(scratch) / f"seed{suffix}", points, colors_rgb=rgb if colors else None,
                           encoding=encoding)
        return path.read_bytes()


def _pcd_with_fields(encoding: str) -> bytes:
    from pypcd4 import Encoding, MetaData, PointCloud

    points, rgb = _cloud_arrays(16)
    rng = _rng()
    columns = [*points.astype(np.float32).T, PointCloud.encode_rgb(rgb), rng.random(16).astype(np.float32),
               rng.integers(0, 9, 16).astype(np.uint16), *rng.integers(-5, 5, (2, 16)).astype(np.int32)]
    metadata = MetaData(fields=("x", "y", "z", "rgb", "intensity", "label", "sig"), size=(4, 4, 4, 4, 4, 2, 4),
                        type=("F", "F", "F", "F", "F", "U", "I"), count=(1, 1, 1, 1, 1, 1, 2), points=16, width=16,
                        viewpoint=(0.1, 0.2, 0.3, 0.7071068, 0.0, 0.7071068, 0.0))
    cloud = PointCloud(metadata, np.rec.fromarrays(columns, dtype=metadata.build_dtype()))
    stream = io.BytesIO()
    cloud.save(stream, encoding=Encoding(encoding))
    return stream.getvalue()


def _ply_with_faces(text: bool) -> bytes:
    import plyfile

    points, rgb = _cloud_arrays(12)
    vertex = np.empty(12, dtype=[("x", "f8"), ("y", "f8"), ("z", "f8"), ("nx", "f4"), ("ny", "f4"), ("nz", "f4"),
                                 ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("quality", "u1")])
    for k, name in enumerate("xyz"):
        vertex[name] = points[:, k]
        vertex["n" + name] = points[:, k]
    for k, name in enumerate(("red", "green", "blue")):
        vertex[name] = rgb[:, k]
    vertex["quality"] = np.arange(12)
    face = np.array([([0, 1, 2],), ([2, 3, 4],), ([4, 5, 6, 7],)], dtype=[("vertex_indices", "O")])
    face["vertex_indices"] = [np.array(f, np.int32) for f in ([0, 1, 2], [2, 3, 4], [4, 5, 6, 7])]
    elements = [plyfile.PlyElement.describe(vertex, "vertex"),
                plyfile.PlyElement.describe(face, "face", len_types={"vertex_indices": "u1"},
                                            val_types={"vertex_indices": "i4"})]
    stream = io.BytesIO()
    plyfile.PlyData(elements, text=text, byte_order=">" if not text else "=").write(stream)
    return stream.getvalue()


def _npy(array: np.ndarray) -> bytes:
    stream = io.BytesIO()
    np.save(stream, array)
    return stream.getvalue()


def _npz(compressed: bool, colors: bool) -> bytes:
    points, rgb = _cloud_arrays()
    stream = io.BytesIO()
    arrays = {"points": points, **({"colors": rgb} if colors else {}), "note": np.arange(3)}
    (np.savez_compressed if compressed else np.savez)(stream, **arrays)
    return stream.getvalue()


def _xyz(colors: bool) -> bytes:
    points, rgb = _cloud_arrays(16)
    rows = [" ".join(f"{v:.6g}" for v in p) + ("" if not colors else " " + " ".join(str(int(c)) for c in q))
            for p, q in zip(points, rgb)]
    return ("# x y z r g b\n" + "\n".join(rows) + "\n").encode()


def _image(fmt: str, mode: str) -> bytes:
    from PIL import Image

    rng = _rng()
    if mode == "I;16":
        image = Image.fromarray(rng.integers(0, 65535, (6, 8), dtype=np.uint16))
    else:
        image = Image.fromarray(rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)).convert(mode)
    stream = io.BytesIO()
    image.save(stream, format=fmt)
    return stream.getvalue()


def _cornell_cloud() -> bytes:
    points, rgb = _cloud_arrays(10)
    header = ("# .PCD v.7 - Point Cloud Data file format\nFIELDS x y z rgb index\nSIZE 4 4 4 4 4\n"
              "TYPE F F F F U\nCOUNT 1 1 1 1 1\nWIDTH 10\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 10\nDATA ascii\n")
    rows = "".join(f"{x * 1000:.4f} {y * 1000:.4f} {z * 1000 + 800:.4f} {float(i * 1000):.6e} {25000 + i}\n"
                   for i, (x, y, z) in enumerate(points))
    return (header + rows).encode()


def _cornell_files() -> dict[str, bytes]:
    rect = b"253.0 319.7\n309.0 324.0\n307.0 350.0\n251.0 345.6\n"
    return {
        "01/pcd0100r.png": _image("PNG", "RGB"),
        "01/pcd0100.txt": _cornell_cloud(),
        "01/pcd0100cpos.txt": rect + b"NaN NaN\n1 2\n3 4\n5 6\n" + rect,
        "01/pcd0100cneg.txt": rect,
        "01/pcd0101r.png": _image("PNG", "RGB"),
        "z.txt": b"0100 3 mug\n0101 4 white plate\n",
    }


_EVIDENCE = b"""// objects seen in the kitchen
/* two databases */
shape = {cylinder, box, round}
hasShape(cup1,cylinder)
!hasShape(cup1,box)
0.7 hasMaterial(cup1,ceramic)
hasAffordance(cup1,pour)
graspRegion(cup1,handle)
---
hasShape(knife1,box)
0.25 !hasAffordance(knife1,cut)
hasMaterial(knife1,metal)
"""


def _package_text(package: str, *parts: str) -> bytes:
    return resources.files(package).joinpath(*parts).read_bytes()


@functools.cache
def _kb_seed() -> bytes:
    import tempfile

    from affordgrasp.datasets.annotations import observations_from_annotations
    from affordgrasp.knowledge.kb import KnowledgeBase
    from affordgrasp.knowledge.schema import default_schema
    from affordgrasp.knowledge.store import save_kb

    schema = default_schema()
    kb = KnowledgeBase(schema).fit(observations_from_annotations(schema)[:8])
    with tempfile.TemporaryDirectory() as scratch:
        return save_kb(kb, Path(scratch) / "kb.ttl").read_bytes()


# --------------------------------------------------------------------------- ROS bags

_CLOUD_TOPIC, _IMAGE_TOPIC = "/camera/points", "/camera/image"


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC)


@functools.cache
def _bag_messages() -> tuple[bytes, bytes]:
    """A serialised PointCloud2 (x y z rgb, float32) and a 4 x 6 rgb8 Image, ROS 1."""
    ts = _typestore()
    points, rgb = _cloud_arrays(20)
    table = np.zeros(20, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
    for k, axis in enumerate("xyz"):
        table[axis] = points[:, k]
    table["rgb"] = (rgb[:, 0].astype(np.uint32) << 16) | (rgb[:, 1].astype(np.uint32) << 8) | rgb[:, 2]
    header = ts.types["std_msgs/msg/Header"](seq=0, stamp=ts.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0),
                                             frame_id="camera")
    field = ts.types["sensor_msgs/msg/PointField"]
    fields = [field(name=n, offset=4 * k, datatype=7 if n != "rgb" else 6, count=1) for k, n in enumerate("xyz")] + [
        field(name="rgb", offset=12, datatype=6, count=1)]
    cloud = ts.types["sensor_msgs/msg/PointCloud2"](
        header=header, height=1, width=20, fields=fields, is_bigendian=False, point_step=16, row_step=320,
        data=table.view(np.uint8), is_dense=True)
    pixels = _rng().integers(0, 256, (4, 6, 3), dtype=np.uint8)
    image = ts.types["sensor_msgs/msg/Image"](header=header, height=4, width=6, encoding="rgb8", is_bigendian=0,
                                              step=18, data=pixels.reshape(-1))
    return (bytes(ts.serialize_ros1(cloud, "sensor_msgs/msg/PointCloud2")),
            bytes(ts.serialize_ros1(image, "sensor_msgs/msg/Image")))


def _write_bag(path: Path, cloud: bytes, image: bytes) -> None:
    from rosbags.rosbag1 import Writer

    ts = _typestore()
    with Writer(path) as writer:
        clouds = writer.add_connection(_CLOUD_TOPIC, "sensor_msgs/msg/PointCloud2", typestore=ts)
        images = writer.add_connection(_IMAGE_TOPIC, "sensor_msgs/msg/Image", typestore=ts)
        writer.write(images, 1_000_000_000, image)
        writer.write(clouds, 1_000_000_000, cloud)


def _bag_file(compression: str | None = None) -> bytes:
    """The seed ROS 1 bag, its chunks uncompressed or compressed (``"bz2"``, ``"lz4"``)."""
    import tempfile

    from rosbags.rosbag1 import Writer

    ts = _typestore()
    cloud, image = _bag_messages()
    with tempfile.TemporaryDirectory() as scratch:
        path = Path(scratch) / "seed.bag"
        if compression is None:
            _write_bag(path, cloud, image)
            return path.read_bytes()
        writer = Writer(path)
        writer.set_compression(Writer.CompressionFormat[compression.upper()])
        with writer:
            clouds = writer.add_connection(_CLOUD_TOPIC, "sensor_msgs/msg/PointCloud2", typestore=ts)
            images = writer.add_connection(_IMAGE_TOPIC, "sensor_msgs/msg/Image", typestore=ts)
            writer.write(images, 1_000_000_000, image)
            writer.write(clouds, 1_000_000_000, cloud)
        return path.read_bytes()


def _mcap_file(zstd_chunks: bool) -> bytes:
    """The seed cloud and image as a ROS 2 MCAP storage file, its chunks uncompressed or zstd."""
    import tempfile

    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ros1, ros2 = _typestore(), get_typestore(Stores.ROS2_HUMBLE)
    raw = []
    for data, msgtype in zip(_bag_messages(), ("sensor_msgs/msg/PointCloud2", "sensor_msgs/msg/Image")):
        message = ros1.deserialize_ros1(data, msgtype)
        header = ros2.types["std_msgs/msg/Header"](stamp=message.header.stamp, frame_id=message.header.frame_id)
        message = dataclasses.replace(message, header=header)
        raw.append(bytes(ros2.serialize_cdr(message, msgtype)))
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(scratch) / "seed"
        writer = Writer(root, version=8, storage_plugin=StoragePlugin.MCAP)
        if zstd_chunks:  # rosbags' MCAP writer compresses each chunk with zstd in this mode
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        with writer:
            clouds = writer.add_connection(_CLOUD_TOPIC, "sensor_msgs/msg/PointCloud2", typestore=ros2)
            images = writer.add_connection(_IMAGE_TOPIC, "sensor_msgs/msg/Image", typestore=ros2)
            writer.write(images, 1_000_000_000, raw[1])
            writer.write(clouds, 1_000_000_000, raw[0])
        return next(root.glob("*.mcap")).read_bytes()


# --------------------------------------------------------------------------- targets


@dataclass(frozen=True)
class Target:
    """A reader under test: how to make its files, load them, and what its result is."""

    name: str
    kind: str  # how check_result reads the result
    seeds: Callable[[], list[Any]]  # valid inputs: bytes, or {relative path: bytes} for a directory
    suffix: str
    load: Callable[[Path], Any]

    def case(self, seed: int, index: int) -> tuple[Any, tuple[str, ...]]:
        """The input of case ``index`` of run ``seed`` and the mutations that made it."""
        rng = np.random.default_rng([seed, _stable_id(self.name), index])
        seeds = _cached_seeds(self.name)
        chosen = seeds[int(rng.integers(len(seeds)))]
        if isinstance(chosen, dict):
            name = sorted(chosen)[int(rng.integers(len(chosen)))]
            data, steps = mutate(chosen[name], rng)
            return {**chosen, name: data}, (name, *steps)
        if isinstance(chosen, tuple):  # bag messages: mutate one, or the written bag file
            which = int(rng.integers(3))
            if which == 2:
                data, steps = mutate(_cached_bag_file(), rng)
                return data, ("bag file", *steps)
            parts = list(chosen)
            parts[which], steps = mutate(parts[which], rng)
            return tuple(parts), (("cloud", "image")[which], *steps)
        return mutate(chosen, rng)

    def write(self, data: Any, directory: Path) -> Path:
        """Write a case's input under ``directory``; the path to give the loader."""
        if isinstance(data, dict):
            root = directory / "set"
            for name, content in data.items():
                (root / name).parent.mkdir(parents=True, exist_ok=True)
                (root / name).write_bytes(content)
            return root
        directory.mkdir(parents=True, exist_ok=True)
        path = directory / f"input{self.suffix}"
        if isinstance(data, tuple):
            _write_bag(path, *data)
        else:
            path.write_bytes(data)
        return path


def _stable_id(name: str) -> int:
    return int.from_bytes(name.encode()[:8].ljust(8, b"\0"), "little") ^ len(name)


@functools.cache
def _cached_seeds(name: str) -> list[Any]:
    return TARGETS[name].seeds()


@functools.cache
def _cached_bag_file() -> bytes:
    return _bag_file()


def _read_cloud(path: Path) -> Any:
    from affordgrasp.io.clouds import read_cloud

    return read_cloud(path)


def _load_images(path: Path) -> tuple[np.ndarray, ...]:
    from affordgrasp.io.images import load_image_array

    return load_image_array(path), load_image_array(path, mode="RGB")


def _load_cornell(root: Path) -> tuple[Any, list[Any]]:
    from affordgrasp.datasets.cornell import read_cornell

    dataset = read_cornell(root, verify_images=True)
    loaded = []
    for sample in dataset.samples:
        loaded.append(sample.load_rgb())
        if sample.cloud_path is not None:
            loaded.append(sample.load_cloud())
    return dataset, loaded


def _load_evidence(path: Path) -> Any:
    from affordgrasp.datasets.pracmln import read_evidence

    return read_evidence(path)


def _load_schema(path: Path) -> Any:
    from affordgrasp.knowledge.schema import read_schema_or_mapping

    return read_schema_or_mapping(str(path))


def _load_hand(path: Path) -> Any:
    from affordgrasp.geometry.hand import load_hand

    return load_hand(path)


def _load_kb(path: Path) -> Any:
    from affordgrasp.knowledge.store import load_kb

    return load_kb(path)


def _load_bag(path: Path) -> list[Any]:
    from affordgrasp.ros.bags import read_bag

    return list(read_bag(path, cloud_topic=_CLOUD_TOPIC, image_topic=_IMAGE_TOPIC))


def _schemas() -> list[bytes]:
    return [_package_text("affordgrasp.knowledge", "schemas", f"{n}.json")
            for n in ("affordgrasp", "ardon2018", "ardon2019", "extended")]


def _hands() -> list[bytes]:
    return [_package_text("affordgrasp", "data", "hands", f"{n}.json") for n in ("icub", "franka_hand")]


TARGETS: dict[str, Target] = {t.name: t for t in (
    Target("pcd_ascii", "cloud", lambda: [_written(".pcd", "ascii"), _pcd_with_fields("ascii")], ".pcd", _read_cloud),
    Target("pcd_binary", "cloud", lambda: [_written(".pcd", "binary"), _pcd_with_fields("binary")], ".pcd",
           _read_cloud),
    Target("pcd_binary_compressed", "cloud",
           lambda: [_written(".pcd", "binary_compressed"), _pcd_with_fields("binary_compressed")], ".pcd", _read_cloud),
    Target("ply_ascii", "cloud", lambda: [_written(".ply", "ascii"), _ply_with_faces(True)], ".ply", _read_cloud),
    Target("ply_binary", "cloud", lambda: [_written(".ply", "binary"), _ply_with_faces(False)], ".ply", _read_cloud),
    Target("npy", "cloud", lambda: [_npy(_cloud_arrays()[0]), _npy(np.column_stack(_cloud_arrays()).astype(np.float32))],
           ".npy", _read_cloud),
    Target("npz", "cloud", lambda: [_npz(False, True), _npz(True, True), _npz(True, False)], ".npz", _read_cloud),
    Target("xyz", "cloud", lambda: [_xyz(True), _xyz(False)], ".xyz", _read_cloud),
    Target("image", "image", lambda: [_image("PNG", "RGB"), _image("PNG", "I;16"), _image("JPEG", "RGB"),
                                      _image("PNG", "P"), _image("TIFF", "RGB")], ".png", _load_images),
    Target("cornell", "cornell", lambda: [_cornell_files()], "", _load_cornell),
    Target("pracmln", "evidence", lambda: [_EVIDENCE], ".db", _load_evidence),
    Target("schema_json", "schema", _schemas, ".json", _load_schema),
    Target("hand_profile", "hand", _hands, ".json", _load_hand),
    Target("kb_turtle", "kb", lambda: [_kb_seed()], ".ttl", _load_kb),
    Target("ros_bag", "bag", lambda: [_bag_messages()], ".bag", _load_bag),
    Target("ros_bag_compressed", "bag", lambda: [_bag_file("bz2"), _bag_file("lz4")], ".bag", _load_bag),
    Target("ros2_mcap", "bag", lambda: [_mcap_file(False), _mcap_file(True)], ".mcap", _load_bag),
)}
"""Every reader fuzzed, by name."""


def seed_is_valid(name: str) -> None:
    """Each seed of ``name`` loads and passes the check (a mutator of broken seeds tests nothing)."""
    import tempfile

    target = TARGETS[name]
    for data in _cached_seeds(name):
        with tempfile.TemporaryDirectory() as scratch:
            check_result(name, target.load(target.write(data, Path(scratch))))

