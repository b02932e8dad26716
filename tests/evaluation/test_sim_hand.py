"""The Franka hand of pybullet_data against the shipped profile: TCP, approach and closing axis."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from affordgrasp.evaluation.sim import execute
from affordgrasp.errors import InputError
from affordgrasp.evaluation.sim.hand import (
    FINGER_JOINT_Z_M,
    FINGER_LINKS,
    franka_hand_urdf,
    palm_from_hand,
    palm_pose,
    tcp_depth_m,
)
from affordgrasp.evaluation.sim.objects import sim_object
from affordgrasp.geometry.hand import load_hand

pytest.importorskip("pybullet")

PROFILE = load_hand("franka_hand")


def test_the_urdf_geometry_gives_the_profiles_numbers() -> None:
    urdf = franka_hand_urdf()
    assert tcp_depth_m() == pytest.approx(PROFILE.grasp_depth_m, abs=5e-4)
    assert 2 * urdf.max_finger_m == pytest.approx(PROFILE.max_opening_m)
    tip = FINGER_JOINT_Z_M + float(execute._finger_mesh_vertices()[:, 2].max())
    assert tip == pytest.approx(PROFILE.finger_depth_m, abs=1e-3)
    # The profile's TCP and axes, stated in panda_link8, land on the simulated palm's pads and y axis.
    transform = palm_from_hand(PROFILE)
    tcp_palm = transform[:3, :3] @ PROFILE.tcp_hand_m + transform[:3, 3]
    assert tcp_palm == pytest.approx([0.0, 0.0, tcp_depth_m()], abs=5e-4)
    assert transform[:3, 2] == pytest.approx([0.0, 0.0, 1.0], abs=1e-9)  # approach: the palm's z
    assert abs(transform[:3, 0] @ [0.0, 1.0, 0.0]) == pytest.approx(1.0, abs=1e-9)  # closing: the fingers' y


def test_a_profile_of_another_robot_is_refused() -> None:
    icub = load_hand("icub")
    with pytest.raises(InputError, match="parent_link"):
        palm_from_hand(icub)


def _far_box() -> execute._World:
    box = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    box.apply_translation((3.0, 3.0, 0.01))
    return execute._World(sim_object("box", box, "plastic"), execute.SimOptions())


def _hit(world: execute._World, start: np.ndarray, end: np.ndarray) -> tuple[int, np.ndarray] | None:
    body, link, _, position, _ = world.client.rayTest(start.tolist(), end.tolist())[0]
    return None if body != world.hand else (link, np.array(position))


@pytest.mark.parametrize("seed", range(4))
def test_a_hand_placed_at_a_pose_has_its_pads_about_the_tcp_and_closes_along_x(seed: int) -> None:
    rng = np.random.default_rng(seed)
    rotation = Rotation.random(random_state=seed).as_matrix()  # product hand axes: x closing, z approach
    palm = rng.uniform(-0.3, 0.3, 3) + np.array([0.0, 0.0, 0.8])
    world = _far_box()
    urdf_palm, urdf_rotation = palm_pose(palm, rotation, palm_from_hand(PROFILE))
    world.place(urdf_palm, Rotation.from_matrix(urdf_rotation).as_quat().tolist())
    closing, approach = rotation[:, 0], rotation[:, 2]
    tcp = palm + PROFILE.grasp_depth_m * approach
    plus = _hit(world, tcp, tcp + 0.06 * closing)
    minus = _hit(world, tcp, tcp - 0.06 * closing)
    assert plus is not None and minus is not None
    assert {plus[0], minus[0]} == set(world.fingers)
    midpoint = 0.5 * (plus[1] + minus[1])
    assert np.linalg.norm(midpoint - tcp) < 1.5e-3
    gap = plus[1] - minus[1]
    # Rays meet a convex shape at its collision margin, about a millimetre out from each pad.
    assert np.linalg.norm(gap) == pytest.approx(PROFILE.max_opening_m, abs=3e-3)
    assert gap / np.linalg.norm(gap) @ closing > 0.999
    # The pads end at the profile's finger depth: a closing ray just short of it meets them, one beyond it does not.
    for depth, meets in ((PROFILE.finger_depth_m - 0.003, True), (PROFILE.finger_depth_m + 0.003, False)):
        start = palm + depth * approach
        assert (_hit(world, start, start + 0.06 * closing) is not None) is meets
    # The fingers' links sit either side of the approach line, along the closing axis.
    left, right = (np.array(world.client.getLinkState(world.hand, j)[4]) for j in world.fingers)
    assert (left - right) / np.linalg.norm(left - right) @ closing > 0.999


def test_the_finger_links_are_named_in_the_urdf() -> None:
    world = _far_box()
    names = [world.client.getJointInfo(world.hand, j)[12].decode() for j in world.fingers]
    assert tuple(names) == FINGER_LINKS


@settings(max_examples=25)
@given(quaternion=arrays(np.float64, 4, elements=st.floats(-1.0, 1.0)).filter(lambda q: np.linalg.norm(q) > 0.1),
       position=arrays(np.float64, 3, elements=st.floats(-1.0, 1.0)))
def test_the_palm_pose_carries_the_hand_frame_back(quaternion: np.ndarray, position: np.ndarray) -> None:
    rotation = Rotation.from_quat(quaternion).as_matrix()
    transform = palm_from_hand(PROFILE)
    palm, palm_rotation = palm_pose(position, rotation, transform)
    back = np.eye(4)
    back[:3, :3], back[:3, 3] = palm_rotation, palm
    back = back @ transform
    assert back[:3, :3] == pytest.approx(rotation, abs=1e-9)
    assert back[:3, 3] == pytest.approx(position, abs=1e-9)
    # The simulated palm's approach (its z) is the hand frame's approach.
    assert palm_rotation[:, 2] == pytest.approx(rotation[:, 2], abs=1e-9)
