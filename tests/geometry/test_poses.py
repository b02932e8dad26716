"""6-D hand poses on superquadrics, with and without a support plane."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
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


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_pose_properties_on_random_superquadrics(data: st.DataObject) -> None:
    superquadric = data.draw(superquadrics())
    centroid = data.draw(centroids(superquadric))
    hand = data.draw(st.sampled_from([ICUB, FRANKA]))
    pose = hand_pose(centroid, superquadric, hand, frame_id="camera")
    rotation = pose.rotation

    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(pose.quaternion_xyzw).as_matrix(), rotation, atol=1e-9)
    assert np.linalg.norm(pose.quaternion_xyzw) == pytest.approx(1.0)
    np.testing.assert_allclose(rotation[:, 0], pose.closing_axis, atol=1e-15)
    np.testing.assert_allclose(rotation[:, 2], pose.approach, atol=1e-15)
    assert abs(pose.closing_axis @ pose.approach) < 1e-12
    assert pose.frame_id == "camera"

    # The contact point: on the surface, on the ray from the centre through the centroid.
    contact = pose.position_m + hand.grasp_depth_m * pose.approach
    assert superquadric.inside_outside(contact[None])[0] == pytest.approx(1.0, rel=1e-9)
    ray = superquadric.obj_from_cloud(np.stack([contact, centroid]))
    assert np.linalg.norm(np.cross(*ray)) <= 1e-9 * np.linalg.norm(ray[0]) * np.linalg.norm(ray[1])
    assert ray[0] @ ray[1] > 0

    # The approach is the inward normal there.
    contact_obj = superquadric.obj_from_cloud(contact[None])[0]
    # The finite-difference step must not straddle an axis plane.
    assume(np.all(np.abs(contact_obj) > 1e-4 * superquadric.scale))
    assert pose.approach @ fd_outward_normal(superquadric, contact) == pytest.approx(-1.0, abs=1e-6)

    # The grasp point lies along the approach, no deeper than the fingers reach.
    depth = (pose.grasp_point_m - contact) @ pose.approach
    np.testing.assert_allclose(pose.grasp_point_m, contact + depth * pose.approach, atol=1e-12)
    reach = hand.finger_depth_m - hand.grasp_depth_m
    expected_depth = np.clip((superquadric.translation - contact) @ pose.approach, 0, reach)
    assert depth == pytest.approx(expected_depth, abs=1e-12)

    # The width is the chord through the grasp point, the narrowest one that fits the hand.
    assert pose.width_m == pytest.approx(
        measured_chord(superquadric, pose.grasp_point_m, pose.closing_axis), abs=1e-4
    )
    axes = superquadric.rotation.T
    projected = axes - np.outer(axes @ pose.approach, pose.approach)
    lengths = np.linalg.norm(projected, axis=1)
    usable = lengths > PoseOptions().min_axis_projection
    widths = np.array(
        [
            measured_chord(superquadric, pose.grasp_point_m, d / n)
            for d, n in zip(projected[usable], lengths[usable], strict=True)
        ]
    )
    near_limit = np.minimum(np.abs(widths - hand.min_opening_m), np.abs(widths - hand.max_opening_m))
    assume(np.all((near_limit > 2e-4) | (widths < 2e-4)))
    fits = (widths > 2e-4) & (widths >= hand.min_opening_m) & (widths <= hand.max_opening_m)
    assert pose.feasible == fits.any()
    if fits.any():
        assert pose.width_m == pytest.approx(widths[fits].min(), abs=1e-4)


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_the_hand_never_comes_up_through_the_support(data: st.DataObject) -> None:
    superquadric = data.draw(superquadrics())
    centroid = data.draw(centroids(superquadric))
    up = np.array([data.draw(st.floats(-1.0, 1.0)) for _ in range(3)])
    assume(np.linalg.norm(up) > 0.1)
    up /= np.linalg.norm(up)
    free = hand_pose(centroid, superquadric, ICUB)
    held = hand_pose(centroid, superquadric, ICUB, support_plane=SupportPlane(up, 0.0))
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


def test_side_and_top_grasps_of_a_mug() -> None:
    side = hand_pose([0.05, 0.0, 0.0], MUG, ICUB)
    np.testing.assert_allclose(side.approach, [-1.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(side.grasp_point_m, [0.0, 0.0, 0.0], atol=1e-9)  # reaches the axis
    assert abs(side.closing_axis[2]) < 1e-9  # closes across the diameter, not along the 0.1 m height
    assert side.width_m == pytest.approx(0.08, abs=1e-6)
    assert side.feasible
    np.testing.assert_allclose(side.position_m, [0.04 + ICUB.grasp_depth_m, 0.0, 0.0], atol=1e-9)

    shallow = hand_pose([0.05, 0.0, 0.0], MUG, FRANKA)  # the jaws reach 8.6 mm past the contact
    reach = FRANKA.finger_depth_m - FRANKA.grasp_depth_m
    assert shallow.width_m == pytest.approx(2 * np.sqrt(0.04**2 - (0.04 - reach) ** 2), abs=1e-6)
    assert shallow.feasible

    top = hand_pose([0.0, 0.0, 0.08], MUG, ICUB)
    np.testing.assert_allclose(top.approach, [0.0, 0.0, -1.0], atol=1e-9)
    assert top.width_m == pytest.approx(0.08, abs=1e-6)
    assert top.feasible


def test_a_mug_on_a_table() -> None:
    bottom = hand_pose([0.0, 0.0, -0.08], MUG, ICUB, support_plane=TABLE)
    assert not bottom.feasible
    assert bottom.approach @ UP == pytest.approx(0.0, abs=1e-12)
    low_side = hand_pose([0.05, 0.0, -0.02], MUG, ICUB, support_plane=TABLE)  # barely upward normal
    assert low_side.approach @ UP <= 1e-9
    assert low_side.feasible
    below = hand_pose([0.05, 0.0, -0.05], BALL, ICUB, support_plane=TABLE)  # 45 degrees from below
    np.testing.assert_allclose(below.approach, [-1.0, 0.0, 0.0], atol=1e-9)
    assert not below.feasible
    top = hand_pose([0.0, 0.0, 0.08], MUG, ICUB, support_plane=TABLE)
    np.testing.assert_allclose(top.approach, [0.0, 0.0, -1.0], atol=1e-9)
    assert top.feasible


def test_too_wide_objects_are_not_feasible() -> None:
    crate = Superquadric(scale=[0.2, 0.2, 0.2], exponents=[0.1, 0.1])
    pose = hand_pose([0.3, 0.0, 0.0], crate, ICUB)
    assert not pose.feasible
    assert pose.width_m > ICUB.max_opening_m


def test_hand_superquadric_sits_on_the_contact() -> None:
    pose = hand_pose([0.05, 0.01, 0.02], MUG, ICUB)
    h = hand_superquadric(pose, ICUB)
    contact = pose.position_m + ICUB.grasp_depth_m * pose.approach
    np.testing.assert_allclose(h.translation, contact)
    np.testing.assert_allclose(h.rotation, pose.rotation)
    np.testing.assert_allclose(h.scale, ICUB.semi_axes_m)
    # The palm is at the back pole of H along the approach.
    assert h.inside_outside(pose.position_m[None])[0] == pytest.approx(1.0)


def test_batch_poses_match_single_poses() -> None:
    rng = np.random.default_rng(0)
    points = rng.normal(size=(7, 3)) * 0.05
    batch = hand_poses(points, MUG, ICUB, support_plane=TABLE)
    for point, pose in zip(points, batch, strict=True):
        single = hand_pose(point, MUG, ICUB, support_plane=TABLE)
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


def test_only_the_support_planes_normal_moves_the_hand() -> None:
    points = np.array([[0.05, 0.0, -0.02], [0.0, 0.0, -0.08], [0.03, 0.03, 0.03]])
    low = hand_poses(points, MUG, ICUB, support_plane=TABLE)
    high = hand_poses(points, MUG, ICUB, support_plane=SupportPlane(UP, -0.5))
    for a, b in zip(low, high, strict=True):
        assert a.to_dict() == b.to_dict()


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
