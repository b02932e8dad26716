"""Hand profiles: the packaged JSON data, the robot frames they state, and the checks on a user's file."""

from __future__ import annotations

import json
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from affordgrasp.errors import InputError
from affordgrasp.geometry.hand import MAX_PROFILE_BYTES, available_hands, load_hand

ICUB = load_hand("icub")


def test_builtin_profiles_load_and_name_their_sources() -> None:
    assert {"icub", "franka_hand"} <= set(available_hands())
    for name in available_hands():
        hand = load_hand(name)
        assert hand.name == name
        assert hand.source.strip()
        assert 0 <= hand.min_opening_m < hand.max_opening_m
        assert 0 < hand.grasp_depth_m <= hand.finger_depth_m
        assert hand.semi_axes_m.shape == (3,) and hand.exponents.shape == (2,)
    assert load_hand().name == "icub"
    assert "iCub" in ICUB.source and "Metta" in ICUB.source
    assert set(ICUB.estimated) <= {"min_opening_m", "max_opening_m", "finger_depth_m", "grasp_depth_m",
                                   "parent_link", "tcp_m", "approach_axis", "closing_axis", "finger_joints"}
    # The iCub's robot frames are not published figures: every one of them says so.
    assert {"parent_link", "tcp_m", "approach_axis", "closing_axis", "finger_joints"} <= set(ICUB.estimated)


def test_unknown_profile_lists_the_available_ones() -> None:
    with pytest.raises(InputError) as error:
        load_hand("shadow_hand")
    assert "shadow_hand" in str(error.value)
    for name in available_hands():
        assert name in str(error.value)


def valid_profile() -> dict:
    return {
        "name": "test_gripper",
        "semi_axes_m": [0.04, 0.01, 0.02],
        "exponents": [0.5, 0.5],
        "min_opening_m": 0.0,
        "max_opening_m": 0.1,
        "finger_depth_m": 0.06,
        "grasp_depth_m": 0.05,
        "source": "test",
    }


def test_profiles_load_from_a_path(tmp_path: Path) -> None:
    path = tmp_path / "gripper.json"
    path.write_text(json.dumps(valid_profile()))
    assert load_hand(path).name == "test_gripper"
    assert load_hand(str(path)).max_opening_m == 0.1


def test_malformed_json_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "broken.json"
    path.write_text('{"name": "x",')
    with pytest.raises(InputError, match="not valid JSON") as error:
        load_hand(path)
    assert str(path) in str(error.value)
    path.write_text("[1, 2]")
    with pytest.raises(InputError, match="expected a JSON object"):
        load_hand(path)


def test_missing_file_names_the_path(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found") as error:
        load_hand(tmp_path / "nope.json")
    assert "nope.json" in str(error.value)


@pytest.mark.parametrize("key", list(valid_profile()))
def test_missing_key_names_the_file_and_key(tmp_path: Path, key: str) -> None:
    data = valid_profile()
    del data[key]
    path = tmp_path / "hand.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=f"missing key '{key}'") as error:
        load_hand(path)
    assert str(path) in str(error.value)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("semi_axes_m", [0.1, 0.1]),
        ("semi_axes_m", "large"),
        ("semi_axes_m", [0.1, 0.0, 0.1]),
        ("exponents", [3.0, 1.0]),
        ("exponents", [1.0, None]),
        ("min_opening_m", -0.01),
        ("max_opening_m", 0.0),
        ("max_opening_m", True),
        ("min_opening_m", 0.2),
        ("grasp_depth_m", 0.07),
        ("finger_depth_m", "6 cm"),
        ("name", ""),
        ("source", 3),
        ("estimated", ["wingspan_m"]),
        ("description", ["not", "text"]),
    ],
)
def test_invalid_values_name_the_file_and_key(tmp_path: Path, key: str, value) -> None:
    data = valid_profile() | {key: value}
    path = tmp_path / "hand.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=key) as error:
        load_hand(path)
    assert str(path) in str(error.value)


# -- the robot frames ----------------------------------------------------------------------------
def _is_rigid(transform: np.ndarray) -> bool:
    rotation = transform[:3, :3]
    return (np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(rotation), 1.0)
            and np.allclose(transform[3], [0, 0, 0, 1]))


@pytest.mark.parametrize("name", ["franka_hand", "icub"])
def test_shipped_profiles_state_their_link_frame_tcp_and_joints(name: str) -> None:
    hand = load_hand(name)
    assert hand.parent_link and hand.finger_joints
    link_from_hand = hand.link_from_hand
    assert _is_rigid(link_from_hand)
    # The hand frame's z and x are the stated approach and closing axes, and its TCP is the stated one.
    np.testing.assert_allclose(link_from_hand[:3, 2], hand.approach_axis, atol=1e-12)
    np.testing.assert_allclose(link_from_hand[:3, 0], hand.closing_axis, atol=1e-12)
    np.testing.assert_allclose(link_from_hand @ np.append(hand.tcp_hand_m, 1.0), np.append(hand.tcp_m, 1.0),
                               atol=1e-12)
    opened, closed = hand.joint_positions(hand.max_opening_m), hand.joint_positions(hand.min_opening_m)
    assert opened.shape == closed.shape == (len(hand.finger_joints),)
    assert not np.allclose(opened, closed)


def test_franka_joints_each_travel_half_the_opening_within_their_range() -> None:
    franka = load_hand("franka_hand")
    assert franka.parent_link == "panda_link8"
    assert franka.joint_names == ("panda_finger_joint1", "panda_finger_joint2")
    np.testing.assert_allclose(franka.joint_positions(0.05), [0.025, 0.025])
    np.testing.assert_allclose(franka.joint_positions(0.5), [0.04, 0.04])  # clipped to the widest opening
    np.testing.assert_allclose(franka.joint_positions(-1.0), [0.0, 0.0])
    np.testing.assert_allclose(franka.tcp_m, [0.0, 0.0, franka.grasp_depth_m])
    with pytest.raises(InputError, match="opening_m"):
        franka.joint_positions(float("nan"))


def _panda_urdf() -> ET.Element:
    pybullet_data = pytest.importorskip("pybullet_data")
    return ET.parse(Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf").getroot()


def test_franka_frames_agree_with_the_panda_urdf() -> None:
    """The closing axis in panda_link8 is panda_hand's finger axis carried by the URDF's fixed joint."""
    joints = {joint.get("name"): joint for joint in _panda_urdf().iter("joint")}
    franka = load_hand("franka_hand")
    hand_joint = joints["panda_hand_joint"]
    assert hand_joint.find("parent").get("link") == franka.parent_link
    assert hand_joint.find("child").get("link") == "panda_hand"
    origin = hand_joint.find("origin")
    link_from_panda_hand = Rotation.from_euler("xyz", [float(v) for v in origin.get("rpy").split()]).as_matrix()
    np.testing.assert_allclose([float(v) for v in origin.get("xyz").split()], 0.0)
    for name in franka.joint_names:
        finger = joints[name]
        assert finger.get("type") == "prismatic" and finger.find("parent").get("link") == "panda_hand"
        axis = link_from_panda_hand @ np.array([float(v) for v in finger.find("axis").get("xyz").split()])
        assert abs(axis @ franka.closing_axis) == pytest.approx(1.0, abs=1e-9)  # along the closing axis
        limit = finger.find("limit")
        assert float(limit.get("upper")) == pytest.approx(franka.joint_positions(franka.max_opening_m)[0])
        assert float(limit.get("lower")) == pytest.approx(franka.joint_positions(franka.min_opening_m)[0])
    np.testing.assert_allclose(link_from_panda_hand @ [0.0, 0.0, 1.0], franka.approach_axis, atol=1e-12)


def _panda_mesh_vertices(name: str) -> np.ndarray:
    pybullet_data = pytest.importorskip("pybullet_data")
    trimesh = pytest.importorskip("trimesh")
    path = Path(pybullet_data.getDataPath()) / "franka_panda" / "meshes" / "collision" / name
    return np.asarray(trimesh.load(path, force="mesh").vertices, dtype=np.float64)


def test_franka_boxes_enclose_the_panda_collision_meshes() -> None:
    """The body box and the open fingers' boxes hold the URDF's hand and finger meshes, tightly."""
    franka = load_hand("franka_hand")
    joints = {joint.get("name"): joint for joint in _panda_urdf().iter("joint")}
    link_from_panda_hand = np.eye(4)
    link_from_panda_hand[:3, :3] = Rotation.from_euler(
        "xyz", [float(v) for v in joints["panda_hand_joint"].find("origin").get("rpy").split()]).as_matrix()
    hand_from_panda_hand = np.linalg.inv(franka.link_from_hand) @ link_from_panda_hand

    def in_hand(points: np.ndarray) -> np.ndarray:
        return points @ hand_from_panda_hand[:3, :3].T + hand_from_panda_hand[:3, 3]

    body, plus, minus = franka.solid_boxes(franka.max_opening_m)
    hand_mesh = in_hand(_panda_mesh_vertices("hand.obj"))
    np.testing.assert_allclose(hand_mesh.min(axis=0), body[0], atol=1e-3)
    np.testing.assert_allclose(hand_mesh.max(axis=0), body[1], atol=1e-3)
    finger = _panda_mesh_vertices("finger.obj")
    joint_z = float(joints["panda_finger_joint1"].find("origin").get("xyz").split()[2])
    travel = float(joints["panda_finger_joint1"].find("limit").get("upper"))
    for box, sign in ((plus, 1.0), (minus, -1.0)):
        # The left finger's mesh on joint1 (+y of panda_hand), the right one turned half a turn about z.
        mesh = finger * np.array([sign, sign, 1.0]) + np.array([0.0, sign * travel, joint_z])
        local = in_hand(mesh)
        np.testing.assert_allclose(local.min(axis=0), box[0], atol=1e-3)
        np.testing.assert_allclose(local.max(axis=0), box[1], atol=1e-3)
    assert franka.finger_depth_m == pytest.approx(plus[1, 2], abs=1e-4)  # the fingertip
    assert {"body_box_m", "finger_box_m"} <= set(franka.estimated) and "finger_depth_m" not in franka.estimated


def test_solid_boxes_follow_the_opening_and_mirror_the_fingers(tmp_path: Path) -> None:
    path = tmp_path / "boxed.json"
    path.write_text(json.dumps(valid_profile() | {"body_box_m": [[-0.1, -0.03, -0.02], [0.1, 0.03, 0.05]],
                                                  "finger_box_m": [[0.0, -0.01, 0.05], [0.02, 0.01, 0.06]]}))
    hand = load_hand(path)
    for opening, clipped in ((0.04, 0.04), (0.5, hand.max_opening_m), (-1.0, hand.min_opening_m)):
        body, plus, minus = hand.solid_boxes(opening)
        np.testing.assert_allclose(body, hand.body_box_m)
        np.testing.assert_allclose(plus, [[clipped / 2, -0.01, 0.05], [clipped / 2 + 0.02, 0.01, 0.06]])
        np.testing.assert_allclose(minus, [[-clipped / 2 - 0.02, -0.01, 0.05], [-clipped / 2, 0.01, 0.06]])
    assert load_hand("icub").solid_boxes(0.05).shape == (0, 2, 3)  # stated by no profile: none


@pytest.mark.parametrize(
    ("key", "value"),
    [("body_box_m", [[0.0, 0.0, 0.0]]), ("body_box_m", [[0.0, 0.0, 0.0], [0.1, 0.1, "z"]]),
     ("body_box_m", [[0.0, 0.0, 0.0], [0.1, 0.0, 0.1]]), ("finger_box_m", "box"),
     ("finger_box_m", [[0.0, 0.0, 0.0], [0.1, 0.1, float("inf")]])],
)
def test_invalid_boxes_name_the_file_and_key(tmp_path: Path, key: str, value) -> None:
    path = tmp_path / "hand.json"
    path.write_text(json.dumps(valid_profile() | {key: value}))
    with pytest.raises(InputError, match=key) as error:
        load_hand(path)
    assert str(path) in str(error.value)


def test_a_profile_without_the_robot_keys_loads_with_the_documented_defaults(tmp_path: Path) -> None:
    path = tmp_path / "plain.json"
    path.write_text(json.dumps(valid_profile()))
    hand = load_hand(path)
    assert hand.parent_link == "test_gripper" and hand.finger_joints == () and hand.joint_names == ()
    np.testing.assert_allclose(hand.link_from_hand, np.eye(4))
    np.testing.assert_allclose(hand.tcp_m, [0.0, 0.0, 0.05])
    assert hand.joint_positions(0.05).shape == (0,)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("closing_axis", [0.0, 0.5, 1.0]),  # not orthogonal to the approach
        ("approach_axis", [0.0, 0.0, 0.0]),
        ("tcp_m", [0.0, 0.0]),
        ("parent_link", ""),
        ("parent_link", 8),
        ("finger_joints", {"name": "j"}),
        ("finger_joints", [{"name": "j", "at_zero": 0.0}]),
        ("finger_joints", [{"name": "j", "at_zero": "0", "per_metre": 0.5}]),
        ("finger_joints", [{"name": "", "at_zero": 0.0, "per_metre": 0.5}]),
        ("finger_joints", [{"name": "j", "at_zero": 0.0, "per_metre": 0.5}] * 2),
        ("max_opening_m", 10**400),
        ("semi_axes_m", [0.04, 10**400, 0.02]),
    ],
)
def test_invalid_robot_keys_name_the_file_and_key(tmp_path: Path, key: str, value) -> None:
    path = tmp_path / "hand.json"
    path.write_text(json.dumps(valid_profile() | {key: value}))
    with pytest.raises(InputError, match=key) as error:
        load_hand(path)
    assert str(path) in str(error.value) and len(str(error.value)) < 400


# -- reading files -------------------------------------------------------------------------------
def test_integers_past_the_digit_limit_and_deep_nesting_are_input_errors(tmp_path: Path) -> None:
    path = tmp_path / "hand.json"
    path.write_text('{"name": "x", "max_opening_m": ' + "9" * 5000 + "}")
    with pytest.raises(InputError, match="not valid JSON"):
        load_hand(path)
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InputError, match="not valid JSON"):
        load_hand(path)


def test_devices_pipes_folders_and_oversized_files_are_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="regular JSON file, got a character device"):
        load_hand(Path("/dev/zero"))
    with pytest.raises(InputError, match="folder"):
        load_hand(tmp_path)
    fifo = tmp_path / "hand.fifo"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="got a pipe"):  # refused before opening: no reader blocks on it
        load_hand(fifo)
    big = tmp_path / "big.json"
    big.write_text(json.dumps(valid_profile() | {"description": " " * MAX_PROFILE_BYTES}))
    with pytest.raises(InputError, match=f"at most {MAX_PROFILE_BYTES} bytes"):
        load_hand(big)
    latin = tmp_path / "latin.json"
    latin.write_bytes(json.dumps(valid_profile() | {"description": "caf\u00e9"}, ensure_ascii=False).encode("latin-1"))
    with pytest.raises(InputError, match="UTF-8"):
        load_hand(latin)


# -- property tests of the parser ------------------------------------------------------------------
lengths_m = st.floats(0.0, 0.5, allow_nan=False)
axes = st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=3, max_size=3).filter(
    lambda v: np.linalg.norm(v) > 0.1)


@st.composite
def valid_profiles(draw: st.DrawFn) -> dict:
    """Profiles that must load: any valid numbers, robot frames with orthogonal axes, joints."""
    low, high = sorted([draw(lengths_m), draw(st.floats(0.001, 0.5, allow_nan=False))])
    depth, finger = sorted([draw(lengths_m), draw(lengths_m)])
    approach = np.array(draw(axes))
    other = np.array(draw(axes))
    closing = np.cross(approach, other)
    if np.linalg.norm(closing) < 1e-3:  # parallel draws: any axis orthogonal to the approach
        closing = np.cross(approach, np.eye(3)[int(np.argmin(np.abs(approach)))])
    joints = draw(st.lists(st.tuples(st.floats(-3.0, 3.0), st.floats(-50.0, 50.0)), max_size=4))
    return valid_profile() | {
        "semi_axes_m": draw(st.lists(st.floats(0.001, 0.3), min_size=3, max_size=3)),
        "exponents": draw(st.lists(st.floats(0.1, 2.0), min_size=2, max_size=2)),
        "min_opening_m": low, "max_opening_m": high, "grasp_depth_m": depth, "finger_depth_m": finger,
        "parent_link": draw(st.text(min_size=1, max_size=12).filter(str.strip)),
        "tcp_m": draw(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)),
        "approach_axis": approach.tolist(), "closing_axis": closing.tolist(),
        "finger_joints": [{"name": f"joint{k}", "at_zero": a, "per_metre": b} for k, (a, b) in enumerate(joints)],
    }


@given(valid_profiles(), st.floats(-1.0, 1.0))
def test_valid_profiles_load_with_their_values_and_a_rigid_link_frame(tmp_path_factory, data, opening_m) -> None:
    path = tmp_path_factory.mktemp("hypothesis") / "hand.json"
    path.write_text(json.dumps(data))
    hand = load_hand(path)
    assert hand.parent_link == data["parent_link"]
    np.testing.assert_allclose(hand.tcp_m, data["tcp_m"])
    approach = np.array(data["approach_axis"])
    np.testing.assert_allclose(hand.approach_axis, approach / np.linalg.norm(approach))
    transform = hand.link_from_hand
    assert _is_rigid(transform)
    np.testing.assert_allclose(transform[:3, :3] @ hand.tcp_hand_m + transform[:3, 3], hand.tcp_m, atol=1e-12)
    clipped = min(max(opening_m, data["min_opening_m"]), data["max_opening_m"])
    np.testing.assert_allclose(hand.joint_positions(opening_m),
                               [j["at_zero"] + j["per_metre"] * clipped for j in data["finger_joints"]])


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**500), 10**500) | st.floats() | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4),
    max_leaves=12,
)
profile_keys = st.sampled_from([*valid_profile(), "estimated", "description", "parent_link", "tcp_m",
                                "approach_axis", "closing_axis", "finger_joints", "body_box_m", "finger_box_m"])


@given(profile_keys, json_values)
def test_any_value_at_any_key_loads_or_is_an_input_error(tmp_path_factory, key, value) -> None:
    path = tmp_path_factory.mktemp("hypothesis") / "hand.json"
    path.write_text(json.dumps(valid_profile() | {key: value}))  # NaN and infinities as Python writes them
    try:
        hand = load_hand(path)
    except InputError as error:
        assert str(path) in str(error)
        return
    assert hand.name and np.isfinite(hand.tcp_m).all() and _is_rigid(hand.link_from_hand)


@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_any_bytes_load_or_are_an_input_error(tmp_path_factory, raw) -> None:
    path = tmp_path_factory.mktemp("hypothesis") / "hand.json"
    path.write_bytes(raw)
    with pytest.raises(InputError):
        load_hand(path)
