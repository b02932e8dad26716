"""Grasps in the formats robot stacks take: MoveIt Grasp dicts and bags, graspnet rows, 4x4 transforms."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Writer1
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from affordgrasp.cli import app
from affordgrasp.cli.predict import GraspFormatName
from affordgrasp.datasets.annotations import builtin_knowledge_base
from affordgrasp.datasets.builtin import build_builtin
from affordgrasp.errors import InputError
from affordgrasp.geometry.hand import load_hand
from affordgrasp.pipeline.core import Pipeline
from affordgrasp.ros._bag_reader import BagObservation
from affordgrasp.ros.bags import GRASPS_TOPIC, MARKERS_TOPIC, write_result_bag
from affordgrasp.ros.grasp_formats import (
    GRASPNET_FROM_HAND,
    GraspExportOptions,
    GraspFormat,
    encode_grasps,
    export_grasps,
    hand_transforms_from,
    tcp_points,
)
from affordgrasp.ros.moveit_types import GRASP_TYPE, MOVEIT_GRASPS_TOPIC, moveit_typestore

runner = CliRunner()
HANDS = ("franka_hand", "icub")
FORMATS = tuple(GraspFormat)
# The TCP is the region's anchor projected radially onto the superquadric: within a few
# millimetres of the region's candidates on these clouds (about 1 mm measured).
ON_REGION_M = 0.005
T0 = 1_720_000_000 * 10**9


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("formats") / "set"
    return build_builtin(root, views=1, elevations_deg=(45.0,), objects=["mug", "lemon"], seed=0)


@pytest.fixture(scope="module")
def predictions(dataset):
    """{hand name: [(view, result)]}: each object predicted with each hand."""
    kb = builtin_knowledge_base()
    out = {}
    for name in HANDS:
        pipeline = Pipeline(kb, hand=name)
        out[name] = [(view, pipeline.predict(view.load_cloud().points_m, support_plane=view.table_plane(),
                                             frame_id="head_camera", name=view.object_name,
                                             rng=np.random.default_rng(0)))
                     for view in dataset.views]
        assert all(result.grasps.after for _, result in out[name])
    return out


def _hand_transforms(result):
    return np.array([np.block([[r.pose.rotation, r.pose.position_m[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])
                     for r in result.grasps.after])


def _decoded(data: bytes, fmt: GraspFormat):
    if fmt in (GraspFormat.graspnet, GraspFormat.transforms):
        return np.load(io.BytesIO(data), allow_pickle=False)
    return json.loads(data)


@pytest.mark.parametrize("hand_name", HANDS)
@pytest.mark.parametrize("fmt", FORMATS, ids=[f.value for f in FORMATS])
def test_every_format_round_trips_and_its_tcp_lands_on_the_region(predictions, hand_name, fmt):
    hand = load_hand(hand_name)
    for _, result in predictions[hand_name]:
        exported = export_grasps(result, fmt, hand=hand)
        back = hand_transforms_from(_decoded(encode_grasps(exported, fmt), fmt), fmt, hand=hand)
        np.testing.assert_allclose(back, _hand_transforms(result), atol=1e-9)
        tcps = tcp_points(back, hand)
        for ranked, tcp in zip(result.grasps.after, tcps, strict=True):
            # The TCP is the palm plus grasp_depth along the approach, and it lies on the line
            # the hand comes in along through the region (inside the object, where the fingers close).
            np.testing.assert_allclose(tcp, ranked.pose.position_m + hand.grasp_depth_m * ranked.pose.approach,
                                       atol=1e-9)
            np.testing.assert_allclose(tcp, ranked.pose.grasp_point_m, atol=1e-9)
            region = result.candidates.points_m[ranked.region.point_indices]
            off_line = region - tcp - np.outer((region - tcp) @ ranked.pose.approach, ranked.pose.approach)
            assert np.linalg.norm(off_line, axis=1).min() < ON_REGION_M


def test_graspnet_rows_approach_along_their_x_as_ours_along_z(predictions):
    hand = load_hand("franka_hand")
    for _, result in predictions["franka_hand"]:
        rows = export_grasps(result, "graspnet", hand=hand)
        assert rows.shape == (len(result.grasps.after), 17) and rows.dtype == np.float64
        for row, ranked in zip(rows, result.grasps.after, strict=True):
            rotation = row[4:13].reshape(3, 3)  # row-major
            assert np.isclose(np.linalg.det(rotation), 1.0) and np.allclose(rotation.T @ rotation, np.eye(3))
            np.testing.assert_allclose(rotation[:, 0], ranked.pose.approach, atol=1e-12)  # graspnet x: approach
            np.testing.assert_allclose(rotation[:, 1], ranked.pose.closing_axis, atol=1e-12)  # y: closing
            np.testing.assert_allclose(row[13:16], ranked.pose.position_m + hand.grasp_depth_m * ranked.pose.approach)
            assert row[0] == ranked.score and row[1] == ranked.pose.width_m
            assert row[2] == pytest.approx(2 * hand.semi_axes_m[1]) and row[16] == -1
            assert row[3] == pytest.approx(hand.finger_depth_m - hand.grasp_depth_m)
    # The frame change is a proper rotation taking our z to graspnet's x.
    np.testing.assert_allclose(GRASPNET_FROM_HAND @ [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    assert np.isclose(np.linalg.det(GRASPNET_FROM_HAND), 1.0)


def test_transforms_are_rigid_hand_to_cloud_with_approach_along_z(predictions):
    _, result = predictions["icub"][0]
    transforms = export_grasps(result, GraspFormat.transforms, hand="icub")
    assert transforms.shape == (len(result.grasps.after), 4, 4)
    for transform, ranked in zip(transforms, result.grasps.after, strict=True):
        np.testing.assert_array_equal(transform[3], [0, 0, 0, 1])
        np.testing.assert_allclose(transform[:3, 2], ranked.pose.approach)
        np.testing.assert_allclose(transform[:3, 0], ranked.pose.closing_axis)
        np.testing.assert_allclose(transform[:3, 3], ranked.pose.position_m)  # the palm


def _vector(d):
    return np.array([d["x"], d["y"], d["z"]])


def test_moveit_grasps_pose_the_parent_link_with_postures_of_the_opening(predictions):
    hand = load_hand("franka_hand")
    options = GraspExportOptions(approach_desired_m=0.12, approach_min_m=0.06, retreat_desired_m=0.2,
                                 retreat_min_m=0.1, max_contact_force_n=40.0, allowed_touch_objects=("mug",))
    _, result = predictions["franka_hand"][0]
    grasps = export_grasps(result, "moveit", hand=hand, stamp_ns=T0 + 42, options=options)
    assert len(grasps) == len(result.grasps.after)
    for rank, (grasp, ranked) in enumerate(zip(grasps, result.grasps.after, strict=True), start=1):
        assert grasp["id"] == f"{result.name}/{rank}" and grasp["grasp_quality"] == ranked.score
        pose = grasp["grasp_pose"]
        assert pose["header"] == {"stamp": {"sec": T0 // 10**9, "nanosec": 42}, "frame_id": "head_camera"}
        q = pose["pose"]["orientation"]
        xyzw = np.array([q["x"], q["y"], q["z"], q["w"]])
        assert np.linalg.norm(xyzw) == pytest.approx(1.0, abs=1e-12)
        link_rotation = Rotation.from_quat(xyzw).as_matrix()  # scipy reads x y z w, as ROS
        # panda_link8 carries panda_hand rotated -45 degrees about z: its z approaches, its y closes.
        panda_hand = link_rotation @ Rotation.from_euler("z", -np.pi / 4).as_matrix()
        np.testing.assert_allclose(panda_hand[:, 2], ranked.pose.approach, atol=1e-9)
        np.testing.assert_allclose(abs(panda_hand[:, 1] @ ranked.pose.closing_axis), 1.0, atol=1e-9)
        # The link sits at the palm (the TCP is 0.1034 m ahead of panda_link8), not at the fingertips.
        np.testing.assert_allclose(_vector(pose["pose"]["position"]), ranked.pose.position_m, atol=1e-9)
        # A w-first reading of the same four numbers is another rotation.
        assert not np.allclose(Rotation.from_quat(np.roll(xyzw, -1)).as_matrix(), link_rotation, atol=1e-3)
        for key, opening in (("pre_grasp_posture", hand.max_opening_m),
                             ("grasp_posture", min(max(ranked.pose.width_m, hand.min_opening_m), hand.max_opening_m))):
            posture = grasp[key]
            assert posture["joint_names"] == ["panda_finger_joint1", "panda_finger_joint2"]
            (point,) = posture["points"]
            np.testing.assert_allclose(point["positions"], [opening / 2, opening / 2])
            assert point["time_from_start"] == {"sec": 0, "nanosec": 500_000_000}
        approach, retreat = grasp["pre_grasp_approach"], grasp["post_grasp_retreat"]
        assert approach["direction"]["header"]["frame_id"] == "panda_link8"
        np.testing.assert_allclose(_vector(approach["direction"]["vector"]), hand.approach_axis)
        np.testing.assert_allclose(_vector(retreat["direction"]["vector"]), -hand.approach_axis)
        assert (approach["desired_distance"], approach["min_distance"]) == (0.12, 0.06)
        assert (retreat["desired_distance"], retreat["min_distance"]) == (0.2, 0.1)
        assert grasp["post_place_retreat"] == retreat
        assert grasp["max_contact_force"] == 40.0 and grasp["allowed_touch_objects"] == ["mug"]


def test_feasible_only_leaves_out_what_the_hand_cannot_close_on(predictions):
    every = [(r, result) for _, result in predictions["icub"] for r in result.grasps.after]
    assert any(not r.pose.feasible for r, _ in every) and any(r.pose.feasible for r, _ in every)
    for _, result in predictions["icub"]:
        rows = export_grasps(result, "graspnet", hand="icub", options=GraspExportOptions(feasible_only=True))
        kept = [r for r in result.grasps.after if r.pose.feasible]
        np.testing.assert_allclose(rows[:, 0], [r.score for r in kept])


def test_bad_formats_options_and_values_are_input_errors(predictions):
    _, result = predictions["icub"][0]
    with pytest.raises(InputError, match="grasp format among json, moveit, graspnet, transforms"):
        export_grasps(result, "ply", hand="icub")
    with pytest.raises(InputError, match="approach_min_m <= approach_desired_m"):
        GraspExportOptions(approach_min_m=0.2)
    with pytest.raises(InputError, match="allowed_touch_objects"):
        GraspExportOptions(allowed_touch_objects="mug")
    with pytest.raises(InputError, match="hand profile among"):
        export_grasps(result, "moveit", hand="shadow_hand")
    with pytest.raises(InputError, match=r"\(N, 17\)"):
        hand_transforms_from(np.zeros((2, 16)), "graspnet", hand="icub")
    with pytest.raises(InputError, match="moveit form"):
        hand_transforms_from([{"grasp_pose": {}}], "moveit", hand="icub")
    with pytest.raises(InputError, match="non-zero quaternions"):
        zero = {"quaternion_xyzw": [0, 0, 0, 0], "position_m": [0, 0, 0]}
        hand_transforms_from({"grasps": {"after": [{"pose": zero}]}}, "json", hand="icub")
    assert {f.value for f in GraspFormatName} == {f.value for f in GraspFormat}  # the CLI's names are the API's


# -- bags -----------------------------------------------------------------------------------------
def test_moveit_grasps_match_the_message_definition_of_ros1():
    ros1 = moveit_typestore(1)
    # The MD5 of moveit_msgs/Grasp that ROS 1 nodes check on connecting.
    assert ros1.generate_msgdef(GRASP_TYPE)[1] == "e26c8fb64f589c33c5d5e54bd7b5e4cb"
    assert [name for name, _ in moveit_typestore(2).fielddefs[GRASP_TYPE][1]] == [
        "id", "pre_grasp_posture", "grasp_posture", "grasp_pose", "grasp_quality", "pre_grasp_approach",
        "post_grasp_retreat", "post_place_retreat", "max_contact_force", "allowed_touch_objects"]


@pytest.mark.parametrize("ros, storage", [(1, "sqlite3"), (2, "sqlite3"), (2, "mcap")],
                         ids=["ros1", "ros2-sqlite3", "ros2-mcap"])
def test_moveit_grasps_in_result_bags_read_back_as_the_dicts(predictions, tmp_path, ros, storage):
    hand = load_hand("franka_hand")
    items = [(BagObservation(index=k, stamp_ns=T0 + k * 10**9 + 7, log_time_ns=T0 + k * 10**9 + 9,
                             frame_id="wrist_camera", points_m=np.zeros((1, 3)), colors_rgb=None, image=None,
                             image_stamp_ns=None), result)
             for k, (_, result) in enumerate(predictions["franka_hand"])]
    out = tmp_path / ("grasps.bag" if ros == 1 else "grasps")
    assert write_result_bag(out, items, ros_version=ros, storage=storage, hand=hand, moveit=True) == len(items)
    with AnyReader([out], default_typestore=moveit_typestore(ros)) as reader:
        assert {c.topic: c.msgtype for c in reader.connections}[MOVEIT_GRASPS_TOPIC] == GRASP_TYPE
        connections = [c for c in reader.connections if c.topic == MOVEIT_GRASPS_TOPIC]
        messages = [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=connections)]
    expected = [(obs, grasp) for obs, result in items
                for grasp in export_grasps(result, "moveit", hand=hand, stamp_ns=obs.stamp_ns, frame_id=obs.frame_id)]
    assert len(messages) == len(expected)
    for (log_time, message), (obs, want) in zip(messages, expected, strict=True):
        assert log_time == obs.log_time_ns and message.id == want["id"]
        assert message.grasp_pose.header.frame_id == "wrist_camera"
        assert (message.grasp_pose.header.stamp.sec, message.grasp_pose.header.stamp.nanosec) == divmod(obs.stamp_ns,
                                                                                                          10**9)
        p, q = message.grasp_pose.pose.position, message.grasp_pose.pose.orientation
        np.testing.assert_allclose([p.x, p.y, p.z], _vector(want["grasp_pose"]["pose"]["position"]), atol=1e-12)
        np.testing.assert_allclose([q.x, q.y, q.z, q.w], [want["grasp_pose"]["pose"]["orientation"][k] for k in "xyzw"],
                                   atol=1e-12)
        assert message.grasp_quality == want["grasp_quality"]
        for key in ("pre_grasp_posture", "grasp_posture"):
            posture = getattr(message, key)
            assert list(posture.joint_names) == want[key]["joint_names"]
            np.testing.assert_allclose(posture.points[0].positions, want[key]["points"][0]["positions"])
            assert posture.points[0].time_from_start.nanosec == 500_000_000
        direction = message.pre_grasp_approach.direction
        assert direction.header.frame_id == "panda_link8"
        np.testing.assert_allclose([direction.vector.x, direction.vector.y, direction.vector.z], hand.approach_axis)
        assert message.pre_grasp_approach.desired_distance == pytest.approx(0.1)  # float32 on the wire
        assert message.post_grasp_retreat.direction.vector.z == -1.0
        assert list(message.allowed_touch_objects) == []
    # Without moveit a bag holds the poses and markers alone.
    plain = tmp_path / ("plain.bag" if ros == 1 else "plain")
    write_result_bag(plain, items, ros_version=ros, storage=storage, hand=hand)
    with AnyReader([plain]) as reader:
        assert {c.topic for c in reader.connections} == {GRASPS_TOPIC, MARKERS_TOPIC}


# -- the command line ------------------------------------------------------------------------------
def test_predict_writes_each_format(dataset, tmp_path):
    view = next(v for v in dataset.views if v.object_name == "mug")
    base = ["predict", "--cloud", str(view.cloud_path), "--model", "none", "--hand", "franka_hand"]
    out = tmp_path / "grasps.npy"
    written = runner.invoke(app, [*base, "--format", "graspnet", "--out", str(out), "--json"])
    assert written.exit_code == 0, written.output
    rows = np.load(out, allow_pickle=False)
    assert json.loads(written.stdout) == {"grasps": len(rows), "format": "graspnet", "out": str(out)}
    assert rows.shape[1:] == (17,) and len(rows) >= 1
    printed = runner.invoke(app, [*base, "--format", "moveit"])
    assert printed.exit_code == 0, printed.output
    grasps = json.loads(printed.stdout)
    assert len(grasps) == len(rows) and grasps[0]["grasp_posture"]["joint_names"][0] == "panda_finger_joint1"
    # The same predictions in both: graspnet's TCP and MoveIt's link agree through the profile.
    hand = load_hand("franka_hand")
    np.testing.assert_allclose(tcp_points(hand_transforms_from(grasps, "moveit", hand=hand), hand), rows[:, 13:16],
                               atol=1e-9)
    transforms = tmp_path / "t.npy"
    assert runner.invoke(app, [*base, "--format", "transforms", "--out", str(transforms)]).exit_code == 0
    np.testing.assert_allclose(np.load(transforms)[:, :3, 2], rows[:, 4:13].reshape(-1, 3, 3)[:, :, 0], atol=1e-12)


@pytest.mark.parametrize("args, message", [
    (["--cloud", "CLOUD", "--format", "graspnet"], "--out FILE.npy"),
    (["--cloud", "CLOUD", "--format", "json", "--out", "OUT"], "--batch"),
    (["--batch", "DATA", "--format", "moveit"], "--format json with --batch"),
    (["--bag", "BAG", "--cloud-topic", "/points", "--format", "moveit"], "without --out-bag"),
    (["--bag", "BAG", "--cloud-topic", "/points", "--format", "graspnet", "--out-bag", "OUT.bag"],
     "moveit with --out-bag"),
    (["--cloud", "CLOUD", "--format", "ply"], "ply"),
])
def test_predict_format_errors_are_one_line(dataset, tmp_path, args, message):
    bag = tmp_path / "in.bag"
    bag.write_bytes(b"")
    names = {"CLOUD": str(dataset.views[0].cloud_path), "OUT": str(tmp_path / "o.npy"), "DATA": str(dataset.root),
             "BAG": str(bag), "OUT.bag": str(tmp_path / "o.bag")}
    result = runner.invoke(app, ["predict", *[names.get(a, a) for a in args]])
    assert result.exit_code != 0
    lines = result.stderr.strip().splitlines()
    assert message in result.stderr and (len(lines) == 1 or "Usage" in result.stderr)
    assert not (tmp_path / "o.npy").exists()


def _cloud_bag(path, views):
    """A ROS 1 bag of one sensor_msgs/PointCloud2 (x y z float32) per view."""
    ts = get_typestore(Stores.ROS1_NOETIC)
    field = ts.types["sensor_msgs/msg/PointField"]
    with Writer1(path) as writer:
        connection = writer.add_connection("/points", "sensor_msgs/msg/PointCloud2", typestore=ts)
        for k, view in enumerate(views):
            points = view.load_cloud().points_m.astype("<f4")
            header = ts.types["std_msgs/msg/Header"](seq=k, stamp=ts.types["builtin_interfaces/msg/Time"](
                sec=T0 // 10**9 + k, nanosec=0), frame_id="head_camera")
            message = ts.types["sensor_msgs/msg/PointCloud2"](
                header=header, height=1, width=len(points),
                fields=[field(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")],
                is_bigendian=False, point_step=12, row_step=12 * len(points), data=points.reshape(-1).view(np.uint8),
                is_dense=True)
            writer.write(connection, T0 + k * 10**9, ts.serialize_ros1(message, message.__msgtype__))
    return path


def test_predict_bag_writes_moveit_grasps_into_the_out_bag(dataset, tmp_path):
    source = _cloud_bag(tmp_path / "in.bag", dataset.views)
    out = tmp_path / "out"
    result = runner.invoke(app, ["predict", "--bag", str(source), "--cloud-topic", "/points", "--out-bag", str(out),
                                 "--format", "moveit", "--hand", "franka_hand", "--model", "none", "--no-plane"])
    assert result.exit_code == 0, result.output
    with AnyReader([out], default_typestore=moveit_typestore(2)) as reader:
        topics = {c.topic: c for c in reader.connections}
        assert set(topics) == {GRASPS_TOPIC, MARKERS_TOPIC, MOVEIT_GRASPS_TOPIC}
        poses = [reader.deserialize(raw, c.msgtype)
                 for c, _, raw in reader.messages(connections=[topics[GRASPS_TOPIC]])]
        grasps = [reader.deserialize(raw, c.msgtype)
                  for c, _, raw in reader.messages(connections=[topics[MOVEIT_GRASPS_TOPIC]])]
    assert len(grasps) == len(poses) >= len(dataset.views)
    hand = load_hand("franka_hand")
    for pose, grasp in zip(poses, grasps, strict=True):
        # The grasp's link pose, carried to the hand frame, is the bag's hand pose.
        link = np.eye(4)
        link[:3, :3] = Rotation.from_quat([getattr(grasp.grasp_pose.pose.orientation, k) for k in "xyzw"]).as_matrix()
        link[:3, 3] = [getattr(grasp.grasp_pose.pose.position, k) for k in "xyz"]
        palm = link @ hand.link_from_hand
        np.testing.assert_allclose(palm[:3, 3], [getattr(pose.pose.position, k) for k in "xyz"], atol=1e-9)
        np.testing.assert_allclose(Rotation.from_matrix(palm[:3, :3]).as_quat(canonical=True),
                                   Rotation.from_quat([getattr(pose.pose.orientation, k) for k in "xyzw"]).as_quat(
                                       canonical=True), atol=1e-9)
