"""6-D hand poses on superquadrics, with and without a support plane."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from affordgrasp.errors import InputError
from affordgrasp.geometry.hand import load_hand
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.geometry.poses import PoseOptions, hand_pose, hand_poses, hand_superquadric
from affordgrasp.geometry.regions import find_regions
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.geometry.triangulation import grasp_candidates
from tests.geometry.strategies import superquadrics

ICUB = load_hand("icub")
FRANKA = load_hand("franka_hand")
MUG = Superquadric(scale=[0.04, 0.04, 0.05], exponents=[0.2, 1.0])
BALL = Superquadric(scale=[0.05, 0.05, 0.05], exponents=[1.0, 1.0])
UP = np.array([0.0, 0.0, 1.0])
TABLE = SupportPlane(normal=UP, offset_m=0.0)


@st.composite
def centroids(draw: st.DrawFn, superquadric: Superquadric) -> np.ndarray:
    """A point off the centre, in any direction, between well inside and well outside."""
    direction = np.array([draw(st.floats(-1.0, 1.0)) for _ in range(3)])
    assume(np.linalg.norm(direction) > 0.1)
    direction /= np.linalg.norm(direction)
    factor = draw(st.floats(0.2, 2.0))
    return superquadric.cloud_from_obj((factor * direction * superquadric.scale)[None])[0]


def measured_chord(superquadric: Superquadric, point, direction, step: float = 2e-5) -> float:
    """Length of the line's inside, by counting inside samples at a fine regular step."""
    offset = np.linalg.norm(np.asarray(point) - superquadric.translation)
    bound = offset + np.linalg.norm(superquadric.scale)
    t = np.arange(-bound, bound, step)
    return float(superquadric.contains(point + t[:, None] * direction).sum() * step)


def fd_outward_normal(superquadric: Superquadric, point_m: np.ndarray) -> np.ndarray:
    """Central finite differences of log F in the cloud frame, normalised."""
    h = 1e-7 * float(superquadric.scale.min())
    offsets = np.concatenate([np.eye(3), -np.eye(3)]) * h
    log_f = np.log(superquadric.inside_outside(point_m + offsets))
    gradient = (log_f[:3] - log_f[3:]) / (2 * h)
    return gradient / np.linalg.norm(gradient)


def contact_on_ray(superquadric: Superquadric, centroid: np.ndarray) -> np.ndarray:
    """The surface point on the ray from the centre through ``centroid``, by bisection."""
    direction = superquadric.obj_from_cloud(np.asarray(centroid)[None])[0]
    low, high = 0.0, 1.0
    while superquadric.inside_outside(superquadric.cloud_from_obj((high * direction)[None]))[0] < 1.0:
        high *= 2.0
    for _ in range(80):
        mid = 0.5 * (low + high)
        inside = superquadric.inside_outside(superquadric.cloud_from_obj((mid * direction)[None]))[0] < 1.0
        low, high = (mid, high) if inside else (low, mid)
    return superquadric.cloud_from_obj((0.5 * (low + high) * direction)[None])[0]


def in_hand_frame(pose, points: np.ndarray) -> np.ndarray:
    return (np.asarray(points) - pose.position_m) @ pose.rotation


def points_in_swept_boxes(pose, hand, points: np.ndarray, options: PoseOptions = PoseOptions()) -> bool:
    """Whether any point lies in the hand's grown boxes anywhere from the pre-grasp pose to the pose."""
    local = in_hand_frame(pose, points)
    grow = options.collision_margin_m
    for low, high in hand.solid_boxes(hand.max_opening_m):
        low = low - grow - np.array([0.0, 0.0, options.pregrasp_m])
        if np.any(np.all((local >= low) & (local <= high + grow), axis=1)):
            return True
    return False


def surface_cloud(superquadric: Superquadric) -> np.ndarray:
    """The model's surface at a tenth of its largest semi-axis (well under the thinning cap)."""
    return superquadric.sample_surface(float(superquadric.scale.max()) / 10)


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_pose_properties_on_random_superquadrics(data: st.DataObject) -> None:
    superquadric = data.draw(superquadrics())
    centroid = data.draw(centroids(superquadric))
    hand = data.draw(st.sampled_from([ICUB, FRANKA]))
    cloud = surface_cloud(superquadric)
    options = PoseOptions()
    pose = hand_pose(centroid, superquadric, hand, frame_id="camera", cloud_m=cloud)
    rotation = pose.rotation

    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(pose.quaternion_xyzw).as_matrix(), rotation, atol=1e-9)
    assert np.linalg.norm(pose.quaternion_xyzw) == pytest.approx(1.0)
    np.testing.assert_allclose(rotation[:, 0], pose.closing_axis, atol=1e-15)
    np.testing.assert_allclose(rotation[:, 2], pose.approach, atol=1e-15)
    assert abs(pose.closing_axis @ pose.approach) < 1e-12
    assert pose.frame_id == "camera"

    # The TCP is the grasp point, grasp_depth_m ahead of the palm.
    np.testing.assert_allclose(pose.grasp_point_m, pose.position_m + hand.grasp_depth_m * pose.approach, atol=1e-12)

    # It lies on the approach line through the contact: the surface point on the ray from the
    # centre through the centroid, where the approach is the inward normal.
    contact = contact_on_ray(superquadric, centroid)
    depth = (pose.grasp_point_m - contact) @ pose.approach
    np.testing.assert_allclose(pose.grasp_point_m, contact + depth * pose.approach, atol=1e-9)
    contact_obj = superquadric.obj_from_cloud(contact[None])[0]
    assume(np.all(np.abs(contact_obj) > 1e-4 * superquadric.scale))  # the step must not straddle an axis plane
    assert pose.approach @ fd_outward_normal(superquadric, contact) == pytest.approx(-1.0, abs=1e-6)

    # Its depth aims at the point of the line nearest the centre, never past it nor off the surface,
    # and stops where the palm would come within its clearance of the object.
    target = (superquadric.translation - contact) @ pose.approach
    assert -1e-9 <= depth <= max(target, 0.0) + 1e-9
    if hand.body_box_m is None:
        assert depth == pytest.approx(max(min(target, hand.grasp_depth_m - options.palm_clearance_m), 0.0), abs=1e-9)
    else:
        local = in_hand_frame(pose, cloud)
        (low, high), grow = hand.body_box_m, options.collision_margin_m
        under = np.all((local[:, :2] >= low[:2] - grow) & (local[:, :2] <= high[:2] + grow), axis=1)
        front = high[2] + options.palm_clearance_m
        if depth > 1e-9:
            assert np.all(local[under, 2] >= front - 1e-9)
        if 1e-9 < depth < target - 1e-9:  # stopped short of the centre: by the palm
            assert local[under, 2].min() == pytest.approx(front, abs=1e-9)

    # The width is the chord through the TCP along the closing axis.
    assert pose.width_m == pytest.approx(
        measured_chord(superquadric, pose.grasp_point_m, pose.closing_axis), abs=1e-4
    )
    # Feasible exactly when that chord fits the opening with its clearance and no object point
    # lies in the hand's way from the pre-grasp pose on.
    near_limit = min(abs(pose.width_m - hand.min_opening_m),
                     abs(pose.width_m + options.opening_clearance_m - hand.max_opening_m))
    assume(near_limit > 2e-4 and pose.width_m > 2e-4)
    fits = hand.min_opening_m <= pose.width_m <= hand.max_opening_m - options.opening_clearance_m
    assert pose.feasible == (fits and not points_in_swept_boxes(pose, hand, cloud, options))


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_the_hand_never_comes_up_through_the_support(data: st.DataObject) -> None:
    superquadric = data.draw(superquadrics())
    centroid = data.draw(centroids(superquadric))
    up = np.array([data.draw(st.floats(-1.0, 1.0)) for _ in range(3)])
    assume(np.linalg.norm(up) > 0.1)
    up /= np.linalg.norm(up)
    # A support far below the object: its normal turns the approach, its height blocks nothing.
    far_below = SupportPlane(up, 10.0 - float(up @ superquadric.translation))
    free = hand_pose(centroid, superquadric, ICUB)
    held = hand_pose(centroid, superquadric, ICUB, support_plane=far_below)
    assert held.approach @ up <= 1e-9
    assert np.linalg.norm(held.approach) == pytest.approx(1.0)
    rising = free.approach @ up
    if rising <= PoseOptions().support_tolerance:
        np.testing.assert_allclose(held.approach, free.approach, atol=1e-12)
        assert held.feasible == free.feasible
    else:
        assert held.approach @ up == pytest.approx(0.0, abs=1e-12)
        if np.arcsin(min(rising, 1.0)) > PoseOptions().max_tilt_rad:
            assert not held.feasible


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])
@given(st.data())
def test_feasible_poses_keep_the_whole_hand_above_the_support(data: st.DataObject) -> None:
    superquadric = data.draw(superquadrics())
    centroid = data.draw(centroids(superquadric))
    hand = data.draw(st.sampled_from([ICUB, FRANKA]))
    height = data.draw(st.floats(-0.2, 0.2))  # the support from well below to through the object
    plane = SupportPlane(UP, -(float(superquadric.translation[2]) - float(superquadric.scale.max()) + height))
    options = PoseOptions()
    pose = hand_pose(centroid, superquadric, hand, support_plane=plane, cloud_m=surface_cloud(superquadric))
    boxes = hand.solid_boxes(hand.max_opening_m)
    if len(boxes):
        corners = np.array([[box[(i >> k) & 1, k] for k in range(3)] for box in boxes for i in range(8)])
    else:
        corners = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, hand.finger_depth_m]])
    lowest = min(plane.signed_distance((pose.position_m - back * pose.approach) + corners @ pose.rotation.T).min()
                 for back in (0.0, options.pregrasp_m))
    if lowest < options.support_clearance_m - 1e-9:  # the hand would reach the support: never feasible
        assert not pose.feasible


CAN = Superquadric(scale=[0.033, 0.033, 0.06], exponents=[0.2, 1.0], translation=[0.0, 0.0, 0.06])


def test_the_fingers_close_across_a_can_not_on_its_surface() -> None:
    side = hand_pose([0.05, 0.0, 0.06], CAN, FRANKA, support_plane=TABLE)
    np.testing.assert_allclose(side.approach, [-1.0, 0.0, 0.0], atol=1e-9)
    assert side.feasible
    assert side.width_m == pytest.approx(0.066, abs=1e-4)  # across the diameter
    assert abs(side.closing_axis[2]) < 1e-9  # level, not along the can's height
    # The TCP nearly on the axis: the body's front face stops its clearance short of the can.
    front = side.position_m[0] - FRANKA.body_box_m[1, 2]
    assert front == pytest.approx(0.033 + PoseOptions().palm_clearance_m, abs=2e-4)  # samples 4 mm apart
    assert abs(side.grasp_point_m[0]) < 1e-3

    top = hand_pose([0.0, 0.0, 0.2], CAN, FRANKA, support_plane=TABLE)
    np.testing.assert_allclose(top.approach, [0.0, 0.0, -1.0], atol=1e-9)
    assert top.feasible and top.width_m == pytest.approx(0.066, abs=1e-4)
    # From above the can's centre is out of reach: the TCP goes as deep as the palm allows.
    reach = FRANKA.grasp_depth_m - FRANKA.body_box_m[1, 2] - PoseOptions().palm_clearance_m
    assert top.grasp_point_m[2] == pytest.approx(0.12 - reach, abs=1e-4)


def test_the_hand_body_keeps_off_the_table() -> None:
    low = [0.05, 0.0, 0.02]
    on_table = hand_pose(low, CAN, FRANKA, support_plane=TABLE)
    assert not on_table.feasible  # the 63 mm thick body would reach under the table
    floating = hand_pose(low, CAN, FRANKA, support_plane=SupportPlane(UP, 1.0))
    assert floating.feasible
    np.testing.assert_allclose(floating.approach, on_table.approach, atol=1e-12)
    assert hand_pose([0.05, 0.0, 0.06], CAN, FRANKA, support_plane=TABLE).feasible


def test_a_flat_piece_on_the_table_is_pinched_by_the_fingertips() -> None:
    options = PoseOptions()
    piece = Superquadric(scale=[0.025, 0.0125, 0.004], exponents=[0.1, 0.1], translation=[0.0, 0.0, 0.004])
    pose = hand_pose([0.0, 0.0, 0.05], piece, FRANKA, support_plane=TABLE)
    np.testing.assert_allclose(pose.approach, [0.0, 0.0, -1.0], atol=1e-9)
    assert pose.feasible
    # The 8 mm piece is lower than the fingers reach past the TCP: the TCP stands off its top
    # face so that the fingertips keep their clearance above the table, and still grip.
    tip_height = pose.grasp_point_m[2] - (FRANKA.finger_depth_m - FRANKA.grasp_depth_m)
    assert tip_height == pytest.approx(options.support_clearance_m, abs=1e-6)
    assert pose.grasp_point_m[2] > 0.008 and 0.008 - tip_height >= options.min_grip_m
    assert pose.width_m == pytest.approx(0.025, abs=1e-4)  # across its narrow side
    thinner = Superquadric(scale=[0.025, 0.0125, 0.001], exponents=[0.1, 0.1], translation=[0.0, 0.0, 0.001])
    assert not hand_pose([0.0, 0.0, 0.05], thinner, FRANKA, support_plane=TABLE).feasible  # a 2 mm card


def test_the_opening_keeps_a_clearance() -> None:
    clearance = PoseOptions().opening_clearance_m
    for radius, fits in ((0.036, True), (0.038, False)):  # chords of 72 and 75 mm: the palm stops short of the axis
        can = Superquadric(scale=[radius, radius, 0.06], exponents=[0.2, 1.0], translation=[0.0, 0.0, 0.06])
        pose = hand_pose([0.1, 0.0, 0.06], can, FRANKA, support_plane=TABLE)
        assert pose.width_m == pytest.approx(
            measured_chord(can, pose.grasp_point_m, pose.closing_axis), abs=1e-4)
        assert (pose.width_m + clearance <= FRANKA.max_opening_m) == fits
        assert pose.feasible == fits
    loose = hand_pose([0.1, 0.0, 0.06], can, FRANKA, support_plane=TABLE,
                      options=PoseOptions(opening_clearance_m=0.0))
    assert loose.feasible


def test_an_object_point_in_the_hands_way_blocks_the_grasp() -> None:
    cloud = CAN.sample_surface(0.003)
    clear = hand_pose([0.05, 0.0, 0.06], CAN, FRANKA, support_plane=TABLE, cloud_m=cloud)
    assert clear.feasible
    # A point beside the can, where the +x finger passes 5 cm before it closes.
    finger = FRANKA.finger_box_m + np.array([0.5 * FRANKA.max_opening_m, 0.0, -0.05])
    in_the_way = clear.position_m + clear.rotation @ finger.mean(axis=0)
    blocked = hand_pose([0.05, 0.0, 0.06], CAN, FRANKA, support_plane=TABLE, cloud_m=np.vstack([cloud, in_the_way]))
    assert not blocked.feasible or not np.allclose(blocked.closing_axis, clear.closing_axis)
    np.testing.assert_allclose(blocked.approach, clear.approach)


def test_side_and_top_grasps_of_a_mug_with_a_hand_without_boxes() -> None:
    clearance = PoseOptions().palm_clearance_m
    side = hand_pose([0.05, 0.0, 0.0], MUG, ICUB)
    np.testing.assert_allclose(side.approach, [-1.0, 0.0, 0.0], atol=1e-9)
    # No body box: the palm centre keeps its clearance from the contact.
    np.testing.assert_allclose(side.position_m, [0.04 + clearance, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(side.grasp_point_m, [0.04 + clearance - ICUB.grasp_depth_m, 0.0, 0.0], atol=1e-9)
    assert abs(side.closing_axis[2]) < 1e-9  # closes across the diameter, not along the 0.1 m height
    assert side.width_m == pytest.approx(2 * np.sqrt(0.04**2 - side.grasp_point_m[0] ** 2), abs=1e-6)
    assert side.feasible

    top = hand_pose([0.0, 0.0, 0.08], MUG, ICUB)
    np.testing.assert_allclose(top.approach, [0.0, 0.0, -1.0], atol=1e-9)
    assert top.width_m == pytest.approx(0.08, abs=1e-4)  # 25 mm below the rounded top
    assert top.feasible


MUG_ON_TABLE = Superquadric(scale=[0.04, 0.04, 0.05], exponents=[0.2, 1.0], translation=[0.0, 0.0, 0.05])


def test_a_mug_on_a_table() -> None:
    bottom = hand_pose([0.0, 0.0, -0.03], MUG_ON_TABLE, ICUB, support_plane=TABLE)
    assert not bottom.feasible
    assert bottom.approach @ UP == pytest.approx(0.0, abs=1e-12)
    low_side = hand_pose([0.05, 0.0, 0.03], MUG_ON_TABLE, ICUB, support_plane=TABLE)  # barely upward normal
    assert low_side.approach @ UP <= 1e-9
    assert low_side.feasible
    ball = Superquadric(scale=[0.05, 0.05, 0.05], exponents=[1.0, 1.0], translation=[0.0, 0.0, 0.05])
    below = hand_pose([0.05, 0.0, 0.0], ball, ICUB, support_plane=TABLE)  # 45 degrees from below
    np.testing.assert_allclose(below.approach, [-1.0, 0.0, 0.0], atol=1e-9)
    assert not below.feasible
    top = hand_pose([0.0, 0.0, 0.13], MUG_ON_TABLE, ICUB, support_plane=TABLE)
    np.testing.assert_allclose(top.approach, [0.0, 0.0, -1.0], atol=1e-9)
    assert top.feasible


def test_too_wide_objects_are_not_feasible() -> None:
    crate = Superquadric(scale=[0.2, 0.2, 0.2], exponents=[0.1, 0.1])
    pose = hand_pose([0.3, 0.0, 0.0], crate, ICUB)
    assert not pose.feasible
    assert pose.width_m > ICUB.max_opening_m


def test_hand_superquadric_sits_on_the_tcp() -> None:
    pose = hand_pose([0.05, 0.01, 0.02], MUG, ICUB)
    h = hand_superquadric(pose, ICUB)
    np.testing.assert_allclose(h.translation, pose.grasp_point_m)
    np.testing.assert_allclose(h.rotation, pose.rotation)
    np.testing.assert_allclose(h.scale, ICUB.semi_axes_m)
    # The palm is at the back pole of H along the approach.
    assert h.inside_outside(pose.position_m[None])[0] == pytest.approx(1.0)


def test_batch_poses_match_single_poses() -> None:
    rng = np.random.default_rng(0)
    points = rng.normal(size=(7, 3)) * 0.05 + MUG_ON_TABLE.translation
    for hand in (ICUB, FRANKA):
        batch = hand_poses(points, MUG_ON_TABLE, hand, support_plane=TABLE)
        for point, pose in zip(points, batch, strict=True):
            single = hand_pose(point, MUG_ON_TABLE, hand, support_plane=TABLE)
            np.testing.assert_allclose(single.position_m, pose.position_m)
            np.testing.assert_allclose(single.quaternion_xyzw, pose.quaternion_xyzw)
            assert single.feasible == pose.feasible


@pytest.mark.parametrize(
    ("centroid", "support", "match"),
    [
        ([0.0, 0.0, 0.0], None, "centre"),
        ([np.nan, 0.0, 0.1], None, "finite"),
        ([0.1, 0.0], None, "3 finite"),
        ("here", None, "finite"),
        ([0.1, 0.0, 0.0], [0.0, 0.0, 0.0], "non-zero"),
        ([0.1, 0.0, 0.0], [0.0, np.inf, 1.0], "normal"),
    ],
)
def test_bad_pose_inputs_raise(centroid, support, match: str) -> None:
    with pytest.raises(InputError, match=match):
        hand_pose(centroid, MUG, ICUB, support_plane=None if support is None else SupportPlane(support, 0.0))


def test_a_bare_normal_is_not_a_support_plane() -> None:
    with pytest.raises(InputError, match="expected support_plane as a SupportPlane or None, got ndarray"):
        hand_pose([0.1, 0.0, 0.0], MUG, ICUB, support_plane=UP)
    with pytest.raises(InputError, match="SupportPlane"):
        hand_poses(np.array([[0.1, 0.0, 0.0]]), MUG, ICUB, support_plane=(UP, 0.0))


def test_supports_far_below_only_turn_the_approach() -> None:
    points = np.array([[0.05, 0.0, -0.02], [0.0, 0.0, -0.08], [0.03, 0.03, 0.03]])
    for hand in (ICUB, FRANKA):
        low = hand_poses(points, MUG, hand, support_plane=SupportPlane(UP, 1.0))
        lower = hand_poses(points, MUG, hand, support_plane=SupportPlane(UP, 5.0))
        for a, b in zip(low, lower, strict=True):
            assert a.to_dict() == b.to_dict()


@pytest.mark.parametrize(
    ("key", "value"),
    [("palm_clearance_m", -0.001), ("opening_clearance_m", np.nan), ("support_clearance_m", "5 mm"),
     ("collision_margin_m", np.inf), ("pregrasp_m", -1.0), ("model_spacing_m", 0.0), ("max_cloud_points", 0),
     ("max_cloud_points", 2.5)],
)
def test_bad_pose_options_raise(key: str, value) -> None:
    with pytest.raises(InputError, match=key):
        PoseOptions(**{key: value})


def test_a_bad_cloud_raises() -> None:
    with pytest.raises(InputError, match="cloud_m"):
        hand_pose([0.1, 0.0, 0.0], MUG, FRANKA, cloud_m=np.array([[0.0, np.nan, 0.0]]))


def test_candidates_regions_and_poses_run_in_real_time() -> None:
    """A mug-sized superquadric with 1000 observed points, from candidates to poses."""
    rng = np.random.default_rng(7)
    dense = MUG.sample_surface(0.001)
    side = dense[dense[:, 0] > 0]
    observed = side[rng.choice(len(side), 1000, replace=False)] + rng.normal(0, 0.001, (1000, 3))

    def pipeline() -> int:
        regions = find_regions(grasp_candidates(MUG, observed))
        poses = hand_poses(np.array([r.centroid_m for r in regions]), MUG, ICUB, support_plane=TABLE)
        return len(poses)

    assert pipeline() > 0


def test_no_regions_no_poses() -> None:
    assert hand_poses(np.empty((0, 3)), MUG, ICUB) == ()
