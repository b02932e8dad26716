"""``affordgrasp predict --bag``: ROS 1 and ROS 2 bags in, JSON lines and result bags out."""

from __future__ import annotations

import json
from importlib import resources

import jsonschema
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore
from typer.testing import CliRunner

from affordgrasp.cli import app
from affordgrasp.datasets.builtin import load_builtin

runner = CliRunner()
SCHEMA_JSON = json.loads(resources.files("affordgrasp").joinpath("data", "prediction.schema.json").read_text())
CLOUDS, IMAGES = "/head/object/points", "/head/object/image"
T0 = 1_710_000_000 * 10**9
# (object, view index, frame, layout): organised or not, coordinate type, byte order, packed color type.
MESSAGES = [("mug", 0, "head_camera", dict(width=30, dtype="f4", bigendian=False, color=7)),
            ("lemon", 1, "wrist_camera", dict(width=None, dtype="f8", bigendian=True, color=None)),
            ("soccer_ball", 0, "head_camera", dict(width=None, dtype="f4", bigendian=True, color=6))]


def _store(ros):
    return get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)


def _header(ts, ros, stamp_ns, frame_id):
    stamp = ts.types["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    return ts.types["std_msgs/msg/Header"](**({"seq": 0} if ros == 1 else {}), stamp=stamp, frame_id=frame_id)


def _cloud(ts, ros, points, colors, *, stamp_ns, frame_id, width, dtype, bigendian, color, truncate=0):
    """PointCloud2 of x y z (NaN-padded rows of ``width``), 4 padding bytes, packed rgb when given."""
    width = len(points) if width is None else width
    height = -(-len(points) // width)
    order, size = (">" if bigendian else "<"), np.dtype(dtype).itemsize
    names, formats, offsets = ["x", "y", "z"], [order + dtype] * 3, [0, size, 2 * size]
    step = 3 * size + 4
    if color is not None:
        names, formats, offsets, step = names + ["rgb"], formats + [order + "u4"], offsets + [step], step + 4
    table = np.zeros(height * width, dtype=np.dtype({"names": names, "formats": formats, "offsets": offsets,
                                                     "itemsize": step}))
    padded = np.full((height * width, 3), np.nan)
    padded[:len(points)] = points
    for k, axis in enumerate("xyz"):
        table[axis] = padded[:, k]
    if color is not None:
        rgb = np.zeros((height * width, 3), np.uint32)
        rgb[:len(points)] = colors
        table["rgb"] = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    data = table.view(np.uint8)
    field = ts.types["sensor_msgs/msg/PointField"]
    datatype = {"f4": 7, "f8": 8}[dtype]
    fields = [field(name=n, offset=o, datatype=datatype, count=1) for n, o in zip("xyz", offsets)]
    if color is not None:
        fields.append(field(name="rgb", offset=offsets[3], datatype=color, count=1))
    return ts.types["sensor_msgs/msg/PointCloud2"](
        header=_header(ts, ros, stamp_ns, frame_id), height=height, width=width, fields=fields, is_bigendian=bigendian,
        point_step=step, row_step=width * step, data=data[:len(data) - truncate], is_dense=False)


def _image(ts, ros, rgb, *, stamp_ns):
    h, w, _ = rgb.shape
    return ts.types["sensor_msgs/msg/Image"](header=_header(ts, ros, stamp_ns, "head_rgb"), height=h, width=w,
                                             encoding="bgr8", is_bigendian=0, step=3 * w,
                                             data=np.ascontiguousarray(rgb[:, :, ::-1]).reshape(-1))


def _write_bag(root, path, ros, storage, *, images, broken=True):
    """The MESSAGES' clouds (700 points each, a few NaN) at 0.5 s apart, then a truncated one."""
    ts = _store(ros)
    dataset = load_builtin(root)
    records = []
    for k, (name, index, frame, layout) in enumerate(MESSAGES):
        view = next(v for v in dataset.views if v.object_name == name and v.view_index == index)
        cloud = view.load_cloud()
        pick = np.sort(np.random.default_rng(k).choice(len(cloud.points_m), min(700, len(cloud.points_m)),
                                                       replace=False))
        points = cloud.points_m[pick].copy()
        points[::50] = np.nan
        stamp = T0 + k * 500_000_000
        records.append((CLOUDS, stamp + 40_000_000, _cloud(ts, ros, points, cloud.colors_rgb[pick], stamp_ns=stamp,
                                                           frame_id=frame, **layout)))
        if images:
            records.append((IMAGES, stamp + 10_000_000, _image(ts, ros, view.load_rgb(), stamp_ns=stamp - 15_000_000)))
    if broken:
        stamp = T0 + len(MESSAGES) * 500_000_000
        cut = _cloud(ts, ros, points, None, stamp_ns=stamp, frame_id="head_camera", truncate=3, **MESSAGES[1][3])
        records.append((CLOUDS, stamp + 40_000_000, cut))
    writer = Writer1(path) if ros == 1 else Writer2(path, version=9, storage_plugin={
        "sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage])
    serialize = ts.serialize_ros1 if ros == 1 else ts.serialize_cdr
    with writer:
        connections = {topic: writer.add_connection(topic, msgtype, typestore=ts) for topic, msgtype in
                       ((CLOUDS, "sensor_msgs/msg/PointCloud2"), (IMAGES, "sensor_msgs/msg/Image"))}
        for topic, log_ns, message in sorted(records, key=lambda r: r[1]):
            writer.write(connections[topic], log_ns, serialize(message, message.__msgtype__))
    return path


def _read_back(path):
    poses, arrays = [], []
    with AnyReader([path]) as reader:
        for connection, log_ns, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            (poses if connection.topic == "/affordgrasp/grasps" else arrays).append((log_ns, message))
    return poses, arrays


def _check_lines_against_bag(lines, out):
    poses, arrays = _read_back(out)
    assert len(arrays) == len(lines)
    assert len(poses) == sum(len(line["grasps"]["after"]) for line in lines)
    start = 0
    for line, (_, array) in zip(lines, arrays, strict=True):
        after = line["grasps"]["after"]
        for region, (_, pose) in zip(after, poses[start:start + len(after)], strict=True):
            assert pose.header.frame_id == line["frame_id"]
            assert pose.header.stamp.sec * 10**9 + pose.header.stamp.nanosec == line["stamp_ns"]
            p, q = pose.pose.position, pose.pose.orientation
            np.testing.assert_allclose([p.x, p.y, p.z], region["pose"]["position_m"], atol=1e-12)
            np.testing.assert_allclose([q.x, q.y, q.z, q.w], region["pose"]["quaternion_xyzw"], atol=1e-12)
        start += len(after)
        assert {m.header.frame_id for m in array.markers} == {line["frame_id"]}
        # DELETEALL, the superquadric, per region its candidates and approach, hands at the best three.
        assert [m.type for m in array.markers[1:]] == [11] + [7, 0] * len(after) + [11] * min(3, len(after))
        for region, arrow in zip(after, array.markers[3::2], strict=False):
            np.testing.assert_allclose([arrow.points[1].x, arrow.points[1].y, arrow.points[1].z],
                                       region["pose"]["position_m"], atol=1e-12)


def _payloads(stdout):
    lines = [json.loads(line) for line in stdout.splitlines()]
    for line in lines:
        jsonschema.validate({k: v for k, v in line.items() if k not in ("index", "stamp_ns", "image_stamp_ns")},
                            SCHEMA_JSON)
    return lines


def test_predict_a_ros1_bag_with_images_writes_a_result_bag(small_builtin, tmp_path):
    bag = _write_bag(small_builtin, tmp_path / "objects.bag", 1, None, images=True)
    out = tmp_path / "grasps.bag"
    result = runner.invoke(app, ["predict", "--bag", str(bag), "--cloud-topic", CLOUDS, "--image-topic", IMAGES,
                                 "--room", "kitchen", "--out-bag", str(out), "--model", "none", "--json"])
    assert result.exit_code == 5, result.output  # the truncated message was skipped; the others are written
    lines = _payloads(result.stdout)
    assert [line["index"] for line in lines] == [0, 1, 2]
    for line, (_, _, frame, _) in zip(lines, MESSAGES, strict=True):
        assert line["frame_id"] == frame and line["name"].startswith("objects.bag:")
        assert line["stamp_ns"] == T0 + 500_000_000 * line["index"]
        assert line["image_stamp_ns"] == line["stamp_ns"] - 15_000_000
        assert line["attributes"]["environment"]["best"] == "kitchen"
        assert line["grasps"]["after"] and all(r["pose"]["frame_id"] == frame for r in line["grasps"]["after"])
        assert line["points"] > 0
    assert lines[0]["attributes"]["category"]["source"] == "imagenet"  # the image reached the pipeline
    warnings = [w for w in result.stderr.splitlines() if w.startswith("warning: skipped")]
    assert len(warnings) == 1 and f"{CLOUDS} message 3" in warnings[0] and "truncated" in warnings[0]
    assert "3 of 4 messages predicted (1 skipped, 0 failed, 0 images skipped)" in result.stderr
    _check_lines_against_bag(lines, out)


@pytest.mark.parametrize("storage, out_name, out_args", [
    ("mcap", "grasps", ["--ros", "2", "--storage", "sqlite3"]),
    ("sqlite3", "grasps", ["--storage", "mcap"]),
    ("mcap", "grasps.bag", []),
])
def test_predict_ros2_bags_in_both_storages(small_builtin, tmp_path, storage, out_name, out_args):
    bag = _write_bag(small_builtin, tmp_path / "objects", 2, storage, images=False, broken=False)
    out = tmp_path / out_name
    result = runner.invoke(app, ["predict", "--bag", str(bag), "--cloud-topic", CLOUDS, "--out-bag", str(out),
                                 "--json", *out_args])
    assert result.exit_code == 0, result.output
    lines = _payloads(result.stdout)
    assert [line["frame_id"] for line in lines] == [frame for _, _, frame, _ in MESSAGES]
    assert all(line["image_stamp_ns"] is None for line in lines)
    _check_lines_against_bag(lines, out)
    if out_name == "grasps":
        wanted = "sqlite3" if "sqlite3" in out_args else "mcap"
        assert {p.suffix for p in out.iterdir()} == {".yaml", {"sqlite3": ".db3", "mcap": ".mcap"}[wanted]}
    # Human output: a line per message and the count; the storage file alone reads too.
    inner = bag / f"objects.{'db3' if storage == 'sqlite3' else 'mcap'}"
    plain = runner.invoke(app, ["predict", "--bag", str(inner), "--cloud-topic", CLOUDS])
    assert plain.exit_code == 0, plain.output
    assert plain.stdout.count("message ") == 3 and "3 of 3 messages predicted" in plain.stdout


@pytest.mark.parametrize("args, message", [
    (["--bag", "BAG", "--cloud-topic", "/nope"], "/nope"),
    (["--bag", "BAG", "--cloud-topic", "CLOUDS", "--image-topic", "/no/images"], "/no/images"),
    (["--bag", "BAG", "--cloud-topic", "IMAGES"], "of type sensor_msgs/msg/PointCloud2"),
    (["--bag", "BAG"], "--cloud-topic"),
    (["--bag", "BAG", "--cloud", "CLOUD", "--cloud-topic", "CLOUDS"], "exactly one of"),
    (["--cloud", "CLOUD", "--cloud-topic", "CLOUDS"], "only with --bag"),
    (["--bag", "BAG", "--cloud-topic", "CLOUDS", "--image", "CROP"], "--image"),
    (["--bag", "BAG", "--cloud-topic", "CLOUDS", "--frame", "base"], "--frame"),
    (["--bag", "BAG", "--cloud-topic", "CLOUDS", "--ros", "2"], "--out-bag"),
    (["--bag", "BAG", "--cloud-topic", "CLOUDS", "--out-bag", "OUT.bag", "--storage", "mcap"], "ROS 2"),
    (["--bag", "BAG", "--cloud-topic", "CLOUDS", "--out-bag", "OUT", "--ros", "1"], "ending in .bag"),
    (["--bag", "BAG", "--cloud-topic", "CLOUDS", "--room", "garage"], "garage"),
    (["--bag", "JUNK", "--cloud-topic", "CLOUDS"], "junk.bag"),
])
def test_predict_bag_errors_are_one_line(small_builtin, tmp_path, args, message):
    bag = _write_bag(small_builtin, tmp_path / "objects.bag", 1, None, images=False, broken=False)
    (tmp_path / "junk.bag").write_bytes(b"not a bag")
    folder = small_builtin / "lemon"
    names = {"BAG": str(bag), "CLOUDS": CLOUDS, "IMAGES": IMAGES, "JUNK": str(tmp_path / "junk.bag"),
             "CLOUD": str(folder / "lemon_e45_00_cloud.ply"), "CROP": str(folder / "lemon_e45_00_crop.png"),
             "OUT.bag": str(tmp_path / "out.bag"), "OUT": str(tmp_path / "out")}
    result = runner.invoke(app, ["predict", *(names.get(a, a) for a in args)])
    assert result.exit_code == 3, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:")
    assert message in lines[0]
    assert not (tmp_path / "out.bag").exists() and not (tmp_path / "out").exists()


def test_a_bag_with_nothing_to_predict_fails_and_writes_nothing(small_builtin, tmp_path):
    ts = _store(2)
    cloud = np.random.default_rng(0).normal(size=(50, 3))
    bag = tmp_path / "broken"
    with Writer2(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection(CLOUDS, "sensor_msgs/msg/PointCloud2", typestore=ts)
        message = _cloud(ts, 2, cloud, None, stamp_ns=T0, frame_id="cam", width=None, dtype="f4", bigendian=False,
                         color=None, truncate=1)
        writer.write(connection, T0, ts.serialize_cdr(message, message.__msgtype__))
        # Two points decode but cannot be modelled: the pipeline's error is a warning.
        message = _cloud(ts, 2, cloud[:2], None, stamp_ns=T0 + 1, frame_id="cam", width=None, dtype="f4",
                         bigendian=False, color=None)
        writer.write(connection, T0 + 1, ts.serialize_cdr(message, message.__msgtype__))
    out = tmp_path / "grasps"
    result = runner.invoke(app, ["predict", "--bag", str(bag), "--cloud-topic", CLOUDS, "--out-bag", str(out)])
    assert result.exit_code == 3, result.output
    lines = result.stderr.strip().splitlines()
    assert lines[0].startswith("warning: skipped") and "truncated" in lines[0]
    assert lines[1].startswith(f"warning: {CLOUDS} message 1:")
    assert lines[-1].startswith("error:") and "got none (2 messages, 1 failed, 1 skipped)" in lines[-1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken"]
