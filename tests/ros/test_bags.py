"""ROS bags in and out: PointCloud2 / Image decoding, topics, errors, result bags read back."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from affordgrasp.datasets.annotations import builtin_knowledge_base
from affordgrasp.datasets.builtin import build_builtin
from affordgrasp.errors import CloudFormatError, InputError
from affordgrasp.ros.bags import GRASPS_TOPIC, MARKERS_TOPIC, read_bag, write_result_bag
from affordgrasp.pipeline.core import Pipeline
from affordgrasp.ros.messages import MarkerOptions, marker_array_dict, pose_stamped_dicts, stamp_dict

CLOUDS, IMAGES = "/camera/object/points", "/camera/object/image"
BAGS = [(1, None), (2, "sqlite3"), (2, "mcap")]
BAG_IDS = ["ros1", "ros2-sqlite3", "ros2-mcap"]
STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
T0 = 1_700_000_000 * 10**9


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    root = tmp_path_factory.mktemp("bag-data") / "set"
    dataset = build_builtin(root, views=1, elevations_deg=(45.0,), objects=["lemon", "mug"], seed=0)
    return {view.object_name: view for view in dataset.views}


def _store(ros):
    return get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)


def _header(ts, ros, stamp_ns, frame_id):
    stamp = ts.types["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    extra = {"seq": 0} if ros == 1 else {}
    return ts.types["std_msgs/msg/Header"](**extra, stamp=stamp, frame_id=frame_id)


def _cloud_msg(ts, ros, points, colors, *, stamp_ns, frame_id, width=None, dtype="f4", bigendian=False,
               color_type=7, row_pad=0, truncate=0):
    """A PointCloud2 of the points (rows of ``width`` if given, NaN-padded), with an intensity
    field, 3 padding bytes after it and, given colors, a packed rgb field of ``color_type``."""
    n = len(points)
    width = n if width is None else width
    height = -(-n // width)
    order = ">" if bigendian else "<"
    size = np.dtype(dtype).itemsize
    names, offsets = ["x", "y", "z", "intensity"], [0, size, 2 * size, 3 * size]
    formats = [order + dtype] * 3 + [order + "f4"]
    step = 3 * size + 4 + 3
    if colors is not None:
        names.append("rgb")
        formats.append(order + "u4")
        offsets.append(step)
        step += 4
    table = np.zeros(height * width, dtype=np.dtype({"names": names, "formats": formats, "offsets": offsets,
                                                     "itemsize": step}))
    padded = np.full((height * width, 3), np.nan)
    padded[:n] = points
    for k, axis in enumerate("xyz"):
        table[axis] = padded[:, k]
    table["intensity"] = np.arange(height * width)
    if colors is not None:
        rgb = np.zeros((height * width, 3), dtype=np.uint32)
        rgb[:n] = colors
        table["rgb"] = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    rows = table.view(np.uint8).reshape(height, width * step)
    data = np.concatenate([rows, np.full((height, row_pad), 0xAB, dtype=np.uint8)], axis=1).reshape(-1)
    data = data[:len(data) - truncate]
    field = ts.types["sensor_msgs/msg/PointField"]
    datatype = {"f4": 7, "f8": 8}[dtype]
    fields = [field(name="x", offset=0, datatype=datatype, count=1),
              field(name="y", offset=size, datatype=datatype, count=1),
              field(name="z", offset=2 * size, datatype=datatype, count=1),
              field(name="intensity", offset=3 * size, datatype=7, count=1)]
    if colors is not None:
        fields.append(field(name="rgb", offset=offsets[-1], datatype=color_type, count=1))
    return ts.types["sensor_msgs/msg/PointCloud2"](
        header=_header(ts, ros, stamp_ns, frame_id), height=height, width=width, fields=fields, is_bigendian=bigendian,
        point_step=step, row_step=width * step + row_pad, data=data, is_dense=False)


def _image_msg(ts, ros, rgb, *, stamp_ns, frame_id, encoding="rgb8"):
    """An Image of the RGB array in ``encoding``, rows padded by 2 bytes."""
    h, w, _ = rgb.shape
    pixels = {"rgb8": rgb, "bgr8": rgb[:, :, ::-1], "mono8": rgb[:, :, :1],
              "rgba8": np.dstack([rgb, np.full((h, w), 255, np.uint8)]),
              "bgra8": np.dstack([rgb[:, :, ::-1], np.full((h, w), 7, np.uint8)]),
              "16UC1": np.zeros((h, w, 2), np.uint8)}[encoding]
    rows = np.concatenate([pixels.reshape(h, -1), np.zeros((h, 2), np.uint8)], axis=1)
    return ts.types["sensor_msgs/msg/Image"](header=_header(ts, ros, stamp_ns, frame_id), height=h, width=w,
                                             encoding=encoding, is_bigendian=0, step=rows.shape[1],
                                             data=rows.reshape(-1))


def _write(path, ros, storage, records):
    """A bag of (topic, log time ns, message or raw bytes) records."""
    ts = _store(ros)
    writer = Writer1(path) if ros == 1 else Writer2(path, version=9, storage_plugin=STORAGES[storage])
    serialize = ts.serialize_ros1 if ros == 1 else ts.serialize_cdr
    with writer:
        connections = {}
        for topic, msgtype in ((CLOUDS, "sensor_msgs/msg/PointCloud2"), (IMAGES, "sensor_msgs/msg/Image")):
            connections[topic] = writer.add_connection(topic, msgtype, typestore=ts)
        for topic, log_ns, message in records:
            raw = message if isinstance(message, bytes) else serialize(message, message.__msgtype__)
            writer.write(connections[topic], log_ns, raw)
    return path


def _bag_path(tmp_path, ros, name="in"):
    return tmp_path / (f"{name}.bag" if ros == 1 else name)


def _grey(rgb):
    return np.repeat(rgb[:, :, :1], 3, axis=2)


def _scene(views, ros):
    """Bag records of every layout, the observations they must give, and the broken messages."""
    ts = _store(ros)
    lemon, mug = views["lemon"].load_cloud(), views["mug"].load_cloud()
    rng = np.random.default_rng(0)
    pick = np.sort(rng.choice(len(mug.points_m), 600, replace=False))
    mug_points, mug_colors = mug.points_m[pick], mug.colors_rgb[pick]
    lemon_points = lemon.points_m.copy()
    lemon_points[::9] = np.nan  # missing depth, dropped on reading
    lemon_points[4, 1] = np.inf
    finite = np.isfinite(lemon_points).all(axis=1)
    crop = views["mug"].load_rgb()
    layouts = [  # (points, colors, kwargs, expected points, expected colors, tolerance)
        (lemon_points, lemon.colors_rgb, dict(width=40, dtype="f4", bigendian=False, color_type=7, row_pad=5),
         lemon_points[finite], lemon.colors_rgb[finite], 1e-6),
        (mug_points, mug_colors, dict(dtype="f8", bigendian=True, color_type=6), mug_points, mug_colors, 0.0),
        (lemon_points, None, dict(width=33, dtype="f8", bigendian=True), lemon_points[finite], None, 0.0),
        (mug_points, mug_colors, dict(dtype="f4", bigendian=True, color_type=7), mug_points, mug_colors, 1e-6),
    ]
    frames = ["head_camera", "wrist_camera", "head_camera", "wrist_camera"]
    records, expected = [], []
    for k, (points, colors, kwargs, want_points, want_colors, atol) in enumerate(layouts):
        stamp = T0 + k * 200_000_000
        records.append((CLOUDS, stamp + 30_000_000, _cloud_msg(ts, ros, points, colors, stamp_ns=stamp,
                                                               frame_id=frames[k], **kwargs)))
        expected.append((stamp, frames[k], want_points, want_colors, atol))
    # Message 4 is cut short, message 5 is not a PointCloud2 at all.
    bad = _cloud_msg(ts, ros, mug_points, mug_colors, stamp_ns=T0 + 800_000_000, frame_id="head_camera", truncate=10)
    records.append((CLOUDS, T0 + 830_000_000, bad))
    records.append((CLOUDS, T0 + 1_030_000_000, b"\x00\x01\x00\x00garbage"))
    # Images: near clouds 0, 1 and 3 (in four encodings), one too far from cloud 2, one undecodable.
    images = [(T0 + 20_000_000, "bgr8"), (T0 + 180_000_000, "rgba8"), (T0 + 180_000_000 + 50_000_000, "mono8"),
              (T0 + 400_000_000 + 150_000_000, "rgb8"), (T0 + 600_000_000 - 5_000_000, "bgra8"),
              (T0 + 600_000_000, "16UC1")]
    for stamp, encoding in images:
        records.append((IMAGES, stamp + 10_000_000, _image_msg(ts, ros, crop, stamp_ns=stamp, frame_id="rgb",
                                                               encoding=encoding)))
    records.sort(key=lambda r: r[0])
    expected_images = [crop, crop, None, crop]
    return records, expected, expected_images


@pytest.mark.parametrize("ros, storage", BAGS, ids=BAG_IDS)
def test_read_bag_decodes_every_layout_and_skips_broken_messages(views, tmp_path, ros, storage):
    records, expected, expected_images = _scene(views, ros)
    path = _write(_bag_path(tmp_path, ros), ros, storage, records)
    bag = read_bag(path, cloud_topic=CLOUDS, image_topic=IMAGES)
    assert bag.ros_version == ros and bag.messages == 6 and bag.images == 5
    observations = list(bag)
    assert [o.index for o in observations] == [0, 1, 2, 3]
    for obs, (stamp, frame, points, colors, atol), image in zip(observations, expected, expected_images, strict=True):
        assert obs.stamp_ns == stamp and obs.frame_id == frame
        assert obs.points_m.dtype == np.float64 and obs.points_m.shape == points.shape
        np.testing.assert_allclose(obs.points_m, points, rtol=atol, atol=atol)
        if colors is None:
            assert obs.colors_rgb is None
        else:
            np.testing.assert_array_equal(obs.colors_rgb, colors)
        if image is None:
            assert obs.image is None and obs.image_stamp_ns is None
        else:
            assert obs.image.shape == image.shape and obs.image.dtype == np.uint8
            assert abs(obs.image_stamp_ns - stamp) <= 100_000_000
    # Cloud 0 got the bgr8 image, cloud 1 the rgba8 one (20 ms nearer than the mono8), cloud 3 the bgra8.
    np.testing.assert_array_equal(observations[0].image, expected_images[0])
    np.testing.assert_array_equal(observations[1].image, expected_images[1])
    np.testing.assert_array_equal(observations[3].image, expected_images[3])
    reasons = {(s.topic, s.index): s.reason for s in bag.skipped}
    assert set(reasons) == {(CLOUDS, 4), (CLOUDS, 5), (IMAGES, 5)}
    assert "truncated" in reasons[CLOUDS, 4]
    assert "PointCloud2" in reasons[CLOUDS, 5]
    assert "16UC1" in reasons[IMAGES, 5]
    assert next(s for s in bag.skipped if s.index == 4).stamp_ns == T0 + 800_000_000
    # A second pass gives the same, and does not repeat the skipped entries.
    again = list(bag)
    assert len(again) == 4 and len(bag.skipped) == 3
    np.testing.assert_array_equal(again[2].points_m, observations[2].points_m)


def test_mono8_is_grey_and_a_lag_of_zero_needs_equal_stamps(views, tmp_path):
    ts = _store(2)
    cloud, crop = views["lemon"].load_cloud(), views["lemon"].load_rgb()
    records = [(CLOUDS, T0, _cloud_msg(ts, 2, cloud.points_m, None, stamp_ns=T0, frame_id="cam")),
               (CLOUDS, T0 + 10, _cloud_msg(ts, 2, cloud.points_m, None, stamp_ns=T0 + 10**8, frame_id="cam")),
               (IMAGES, T0, _image_msg(ts, 2, crop, stamp_ns=T0, frame_id="cam", encoding="mono8"))]
    path = _write(tmp_path / "grey", 2, "mcap", records)
    first, second = read_bag(path, cloud_topic=CLOUDS, image_topic=IMAGES, max_image_lag_s=0.0)
    np.testing.assert_array_equal(first.image, _grey(crop))
    assert second.image is None
    # Without an image topic no image is matched; the .mcap storage file reads on its own.
    (only,) = [o for o in read_bag(path / "grey.mcap", cloud_topic=CLOUDS) if o.index == 0]
    assert only.image is None and only.colors_rgb is None
    np.testing.assert_allclose(only.points_m, cloud.points_m, atol=1e-6)


def test_bad_field_layouts_are_skipped_with_their_reason(views, tmp_path):
    ts = _store(1)
    cloud = views["lemon"].load_cloud()
    field = ts.types["sensor_msgs/msg/PointField"]
    int_z = _cloud_msg(ts, 1, cloud.points_m, None, stamp_ns=T0, frame_id="cam")
    int_z.fields[2] = field(name="z", offset=8, datatype=5, count=1)
    no_z = _cloud_msg(ts, 1, cloud.points_m, None, stamp_ns=T0, frame_id="cam")
    del no_z.fields[2]
    outside = _cloud_msg(ts, 1, cloud.points_m, None, stamp_ns=T0, frame_id="cam")
    outside.fields[2] = field(name="z", offset=outside.point_step - 2, datatype=7, count=1)
    overlap = _cloud_msg(ts, 1, cloud.points_m, None, stamp_ns=T0, frame_id="cam")
    overlap.fields[1] = field(name="y", offset=2, datatype=7, count=1)
    short_rows = _cloud_msg(ts, 1, cloud.points_m, None, stamp_ns=T0, frame_id="cam")
    short_rows.row_step = short_rows.point_step  # fewer bytes per row than points in it
    good = _cloud_msg(ts, 1, cloud.points_m, cloud.colors_rgb, stamp_ns=T0, frame_id="cam", width=50)
    messages = [int_z, no_z, outside, overlap, short_rows, good]
    path = _write(tmp_path / "layouts.bag", 1, None, [(CLOUDS, T0 + k, m) for k, m in enumerate(messages)])
    bag = read_bag(path, cloud_topic=CLOUDS)
    (obs,) = list(bag)
    assert obs.index == 5 and len(obs.points_m) == len(cloud.points_m)
    reasons = [s.reason for s in bag.skipped]
    assert [s.index for s in bag.skipped] == [0, 1, 2, 3, 4]
    assert "FLOAT32 or FLOAT64, got INT32" in reasons[0]
    assert "x, y and z" in reasons[1]
    assert "within point_step" in reasons[2]
    assert "overlap" in reasons[3]
    assert "row_step" in reasons[4]


def test_missing_topics_and_unreadable_bags_are_cloud_format_errors(views, tmp_path):
    ts = _store(1)
    cloud = views["lemon"].load_cloud()
    path = _write(tmp_path / "one.bag", 1, None, [(CLOUDS, T0, _cloud_msg(ts, 1, cloud.points_m, None, stamp_ns=T0,
                                                                          frame_id="cam"))])
    with pytest.raises(CloudFormatError, match="/no/such/topic.*/camera/object/points"):
        read_bag(path, cloud_topic="/no/such/topic")
    with pytest.raises(CloudFormatError, match="/no/images"):
        read_bag(path, cloud_topic=CLOUDS, image_topic="/no/images")
    with pytest.raises(CloudFormatError, match="of type sensor_msgs/msg/Image, got sensor_msgs/msg/PointCloud2"):
        read_bag(path, cloud_topic=CLOUDS, image_topic=CLOUDS)
    broken = tmp_path / "broken.bag"
    broken.write_bytes(b"#ROSBAG V2.0\nnot really")
    with pytest.raises(CloudFormatError, match="broken.bag"):
        read_bag(broken, cloud_topic=CLOUDS)
    with pytest.raises(CloudFormatError, match="absent"):
        read_bag(tmp_path / "absent", cloud_topic=CLOUDS)
    not_a_bag = tmp_path / "folder"
    not_a_bag.mkdir()
    with pytest.raises(CloudFormatError, match="folder"):
        read_bag(not_a_bag, cloud_topic=CLOUDS)
    with pytest.raises(InputError, match="max_image_lag_s"):
        read_bag(path, cloud_topic=CLOUDS, max_image_lag_s=-1.0)


@pytest.fixture(scope="module")
def predicted(views, tmp_path_factory):
    """Two observations of a ROS 1 bag and their predictions."""
    ts = _store(1)
    records, names = [], ("lemon", "mug")
    for k, (name, frame) in enumerate(zip(names, ("head_camera", "wrist_camera"))):
        cloud = views[name].load_cloud()
        pick = np.sort(np.random.default_rng(k).choice(len(cloud.points_m), min(800, len(cloud.points_m)),
                                                       replace=False))
        records.append((CLOUDS, T0 + k * 10**9 + 5, _cloud_msg(ts, 1, cloud.points_m[pick], cloud.colors_rgb[pick],
                                                                stamp_ns=T0 + k * 10**9 + 123, frame_id=frame)))
    path = _write(tmp_path_factory.mktemp("predicted") / "in.bag", 1, None, records)
    pipeline = Pipeline(builtin_knowledge_base())
    items = [(obs, pipeline.predict(obs.points_m, colors_rgb=obs.colors_rgb, frame_id=obs.frame_id,
                                    support_plane=views[names[obs.index]].table_plane(), rng=np.random.default_rng(0)))
             for obs in read_bag(path, cloud_topic=CLOUDS)]
    assert len(items) == 2 and all(result.grasps.after for _, result in items)
    return items, pipeline.hand


def _read_back(path):
    with AnyReader([path]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            GRASPS_TOPIC: "geometry_msgs/msg/PoseStamped", MARKERS_TOPIC: "visualization_msgs/msg/MarkerArray"}
        return [(c.topic, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()]


@pytest.mark.parametrize("ros, storage", BAGS, ids=BAG_IDS)
def test_result_bag_reads_back_as_the_dicts(predicted, tmp_path, ros, storage):
    items, hand = predicted
    out = _bag_path(tmp_path, ros, "grasps")
    assert write_result_bag(out, iter(items), ros_version=ros, storage=storage or "sqlite3", hand=hand) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]  # nothing left beside it
    messages = _read_back(out)
    poses = [(t, m) for topic, t, m in messages if topic == GRASPS_TOPIC]
    arrays = [(t, m) for topic, t, m in messages if topic == MARKERS_TOPIC]
    assert len(poses) == sum(len(r.grasps.after) for _, r in items) and len(arrays) == 2
    start = 0
    for (obs, result), (array_time, array) in zip(items, arrays, strict=True):
        mine = poses[start:start + len(result.grasps.after)]
        start += len(mine)
        for (log_time, pose), ranked in zip(mine, result.grasps.after, strict=True):
            assert log_time == obs.log_time_ns
            assert pose.header.frame_id == obs.frame_id
            assert (pose.header.stamp.sec, pose.header.stamp.nanosec) == divmod(obs.stamp_ns, 10**9)
            p, q = pose.pose.position, pose.pose.orientation
            np.testing.assert_allclose([p.x, p.y, p.z], ranked.pose.position_m, atol=1e-12)
            np.testing.assert_allclose([q.x, q.y, q.z, q.w], ranked.pose.quaternion_xyzw, atol=1e-12)
        want = marker_array_dict(result, stamp_ns=obs.stamp_ns, hand=hand)["markers"]
        assert array_time == obs.log_time_ns and len(array.markers) == len(want)
        for marker, expected in zip(array.markers, want, strict=True):
            assert (marker.ns, marker.id, marker.type, marker.action) == (
                expected["ns"], expected["id"], expected["type"], expected["action"])
            assert marker.header.frame_id == obs.frame_id and marker.frame_locked is False
            assert (marker.lifetime.sec, marker.lifetime.nanosec) == (0, 0)
            got = np.array([[v.x, v.y, v.z] for v in marker.points]).reshape(-1, 3)
            np.testing.assert_allclose(got, [[v["x"], v["y"], v["z"]] for v in expected["points"]] or np.empty((0, 3)),
                                       atol=1e-12)
            np.testing.assert_allclose([marker.color.r, marker.color.a],
                                       [expected["color"]["r"], expected["color"]["a"]], atol=1e-6)


def test_marker_array_shows_the_model_candidates_approaches_and_hands(predicted):
    items, _ = predicted
    obs, result = items[1]
    after = result.grasps.after
    markers = marker_array_dict(result, stamp_ns=obs.stamp_ns, hand="icub")["markers"]
    types = [m["type"] for m in markers]
    hands = min(3, len(after))
    assert markers[0]["action"] == 3 and all(m["action"] == 0 for m in markers[1:])
    assert types[1:] == [11] + [7, 0] * len(after) + [11] * hands
    assert [m["id"] for m in markers] == list(range(len(markers)))
    assert {m["header"]["frame_id"] for m in markers} == {"wrist_camera"}
    for k, ranked in enumerate(after):
        spheres, arrow = markers[2 + 2 * k], markers[3 + 2 * k]
        points = np.array([[p["x"], p["y"], p["z"]] for p in spheres["points"]])
        np.testing.assert_allclose(points, result.candidates.points_m[ranked.region.point_indices])
        tail, tip = (np.array([p["x"], p["y"], p["z"]]) for p in arrow["points"])
        np.testing.assert_allclose(tip, ranked.pose.position_m)
        np.testing.assert_allclose((tip - tail) / np.linalg.norm(tip - tail), ranked.pose.approach, atol=1e-12)
    for mesh in (markers[1], *markers[-hands:]):
        assert len(mesh["points"]) % 3 == 0 and len(mesh["points"]) >= 300
        assert mesh["pose"]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    # The superquadric's triangles lie on it: the inside-outside function is 1 at every vertex.
    vertices = np.array([[p["x"], p["y"], p["z"]] for p in markers[1]["points"]])
    sq = result.fitted.superquadric
    local = (vertices - sq.translation) @ sq.rotation
    e1, e2 = sq.exponents
    a = np.abs(local / sq.scale)
    f = (a[:, 0] ** (2 / e2) + a[:, 1] ** (2 / e2)) ** (e2 / e1) + a[:, 2] ** (2 / e1)
    np.testing.assert_allclose(f, 1.0, atol=1e-6)
    kept = marker_array_dict(result, stamp_ns=0, options=MarkerOptions(clear_previous=False, hands=0))["markers"]
    assert [m["type"] for m in kept] == [11] + [7, 0] * len(after)


def test_pose_dicts_carry_the_stamp_and_frame(predicted):
    items, _ = predicted
    obs, result = items[0]
    poses = pose_stamped_dicts(result, stamp_ns=obs.stamp_ns)
    assert len(poses) == len(result.grasps.after)
    assert poses[0]["header"] == {"stamp": {"sec": obs.stamp_ns // 10**9, "nanosec": 123}, "frame_id": "head_camera"}
    assert set(poses[0]["pose"]) == {"position", "orientation"}
    renamed = pose_stamped_dicts(result, stamp_ns=5, frame_id="head")
    assert renamed[0]["header"]["frame_id"] == "head" and renamed[0]["pose"] == poses[0]["pose"]
    assert stamp_dict(-1) == {"sec": -1, "nanosec": 999_999_999}
    with pytest.raises(InputError, match="integer nanoseconds"):
        stamp_dict(1.5)
    with pytest.raises(InputError, match="hands"):
        MarkerOptions(hands=-1)


def test_result_bags_are_written_whole_or_not_at_all(predicted, tmp_path):
    items, hand = predicted

    def failing():
        yield items[0]
        raise RuntimeError("interrupted")

    out = tmp_path / "grasps"
    with pytest.raises(RuntimeError, match="interrupted"):
        write_result_bag(out, failing(), ros_version=2, storage="mcap", hand=hand)
    assert list(tmp_path.iterdir()) == []
    # An existing ROS 2 bag is replaced; a ROS 1 file likewise.
    write_result_bag(out, items, ros_version=2, storage="mcap", hand=hand)
    write_result_bag(out, items[:1], ros_version=2, storage="sqlite3", hand=hand)
    assert sorted(p.name for p in out.iterdir()) == ["grasps.db3", "metadata.yaml"]
    assert sum(topic == MARKERS_TOPIC for topic, _, _ in _read_back(out)) == 1
    ros1 = tmp_path / "grasps.bag"
    write_result_bag(ros1, items, ros_version=1, hand=hand)
    write_result_bag(ros1, items[:1], ros_version=1, hand=hand)
    assert sum(topic == MARKERS_TOPIC for topic, _, _ in _read_back(ros1)) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grasps", "grasps.bag"]
    other = tmp_path / "results"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    for path, ros, storage, message in [(other, 2, "mcap", "absent or a ROS 2 bag"),
                                        (tmp_path / "x.db", 1, "sqlite3", "ending in .bag"),
                                        (tmp_path / "x.bag", 2, "mcap", "not ending in .bag"),
                                        (out, 2, "zip", "storage"), (out, 3, "mcap", "ros_version")]:
        with pytest.raises(InputError, match=message):
            write_result_bag(path, items, ros_version=ros, storage=storage, hand=hand)
    assert (other / "notes.txt").read_text() == "keep"
