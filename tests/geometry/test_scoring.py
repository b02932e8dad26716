"""Affordance-constrained grasps: the central band for containers, clearance above the support, the options."""

from __future__ import annotations

import numpy as np
import pytest

from affordgrasp.errors import InputError
from affordgrasp.evaluation.synthetic import view_cloud
from affordgrasp.geometry.hand import load_hand
from affordgrasp.geometry.scoring import ScoringOptions, constrained_grasps
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.geometry.triangulation import grasp_candidates
from affordgrasp.pipeline.core import fit_cloud
from tests.geometry.tabletop import camera_view, standing_object


@pytest.fixture(scope="module")
def cup():
    truth, plane = standing_object([0.04, 0.04, 0.06], [0.1, 1.0])
    return camera_view(truth), plane


def test_containers_are_grasped_on_the_central_band(cup):
    points, plane = cup
    fitted = fit_cloud(points, viewpoint=np.zeros(3), support_plane=plane, rng=np.random.default_rng(0))
    candidates = grasp_candidates(fitted.superquadric, fitted.points_m)
    hand = load_hand("icub")
    grasps = constrained_grasps(candidates, fitted.superquadric, hand, contain=True, support_plane=fitted.support_plane)
    assert grasps.contain and grasps.band == (3, 4, 5, 6)
    assert grasps.before and grasps.after
    for region in grasps.after:
        assert set(region.slabs) <= {3, 4, 5, 6}
        assert region.affordance_fit == 1.0
    np.testing.assert_allclose(grasps.vertical, plane.normal)
    # each band region is one side of the cup: its centroid is well off the axis
    off_axis = [np.linalg.norm(np.cross(r.region.centroid_m - fitted.superquadric.translation, grasps.vertical))
                for r in grasps.after]
    assert min(off_axis) > 0.02
    assert [r.score for r in grasps.after] == sorted((r.score for r in grasps.after), reverse=True)
    others = constrained_grasps(candidates, fitted.superquadric, hand, contain=False, support_plane=fitted.support_plane)
    assert not others.contain and len(others.after) == len(others.before)


def test_regions_near_the_support_are_penalised():
    truth, plane = standing_object([0.05, 0.05, 0.012], [0.1, 1.0])  # a flat puck, like the candle of thesis table 5.3
    fitted = fit_cloud(camera_view(truth), viewpoint=np.zeros(3), support_plane=plane, rng=np.random.default_rng(0))
    candidates = grasp_candidates(fitted.superquadric, fitted.points_m)
    grasps = constrained_grasps(candidates, fitted.superquadric, load_hand("icub"), contain=False,
                                support_plane=fitted.support_plane)
    assert grasps.after
    for region in grasps.after:
        assert region.height_m < 0.025 and region.clearance < 1.0
        assert region.score == pytest.approx(region.density * region.affordance_fit * region.clearance * region.opening)


def test_complete_cloud_gets_a_stable_pose():
    """A closed ellipsoid is one region round the whole object; its pose must not depend on noise."""
    truth = Superquadric(scale=np.array([0.04, 0.03, 0.05]), exponents=np.array([1.0, 1.0]), translation=np.array([0, 0, 0.6]))
    points = view_cloud(truth, np.random.default_rng(1), n_points=3000, noise=0.005).points_m
    poses = []
    for seed in (0, 1):
        fitted = fit_cloud(points, complete=True, rng=np.random.default_rng(seed))
        candidates = grasp_candidates(fitted.superquadric, fitted.points_m)
        grasps = constrained_grasps(candidates, fitted.superquadric, load_hand("icub"), contain=False, up=[0, 0, 1])
        assert grasps.after
        poses.append(grasps.after[0].pose)
        # the hand goes to a candidate of the region, on the surface, not to its centroid near the centre
        region = grasps.after[0].region
        assert np.min(np.linalg.norm(candidates.points_m[region.point_indices] - poses[-1].grasp_point_m, axis=1)) < 0.06
    assert poses[0].approach @ poses[1].approach > 0.9


def test_sparse_clouds_still_get_regions_for_every_affordance():
    truth, plane = standing_object([0.1, 0.1, 0.1], [1.0, 1.0])  # a 20 cm ball seen by 60 points
    points = view_cloud(truth, np.random.default_rng(0), n_points=60, partial=True, noise=0.01).points_m
    fitted = fit_cloud(points, viewpoint=np.zeros(3), support_plane=plane, rng=np.random.default_rng(0))
    candidates = grasp_candidates(fitted.superquadric, fitted.points_m)
    for contain in (False, True):
        grasps = constrained_grasps(candidates, fitted.superquadric, load_hand("icub"), contain=contain,
                                    support_plane=fitted.support_plane)
        assert grasps.after, contain


def test_scoring_options_are_checked():
    with pytest.raises(InputError, match="infeasible_factor"):
        ScoringOptions(infeasible_factor=1.5)
    with pytest.raises(InputError, match="clearance_m"):
        ScoringOptions(clearance_m=0.0)


def test_a_bare_normal_is_not_a_support_plane():
    cup = Superquadric(scale=[0.04, 0.04, 0.06], exponents=[0.1, 1.0])
    with pytest.raises(InputError, match="expected support_plane as a SupportPlane or None, got ndarray"):
        constrained_grasps(grasp_candidates(cup), cup, load_hand("icub"), contain=True, support_plane=np.array([0, 0, 1.0]))


def test_franka_grasps_keep_the_hand_off_the_table_and_rank_the_feasible_first():
    truth, plane = standing_object([0.033, 0.033, 0.06], [0.2, 1.0])  # a soda can
    fitted = fit_cloud(camera_view(truth), viewpoint=np.zeros(3), support_plane=plane, rng=np.random.default_rng(0))
    candidates = grasp_candidates(fitted.superquadric, fitted.points_m)
    franka = load_hand("franka_hand")
    grasps = constrained_grasps(candidates, fitted.superquadric, franka, contain=False,
                                support_plane=fitted.support_plane)
    assert grasps.after and grasps.after[0].pose.feasible
    corners = np.array([[box[(i >> k) & 1, k] for k in range(3)]
                        for box in franka.solid_boxes(franka.max_opening_m) for i in range(8)])
    for region in grasps.after:
        assert region.opening == (1.0 if region.pose.feasible else ScoringOptions().infeasible_factor)
        if region.pose.feasible:
            world = region.pose.position_m + corners @ region.pose.rotation.T
            assert fitted.support_plane.signed_distance(world).min() > 0.0
    # Object points all round the can (a sleeve 1 cm out) leave the hand no way in.
    sleeve = Superquadric(scale=[0.043, 0.043, 0.07], exponents=[0.2, 1.0], rotation=fitted.superquadric.rotation,
                          translation=fitted.superquadric.translation).sample_surface(0.003)
    boxed = constrained_grasps(candidates, fitted.superquadric, franka, contain=False,
                               support_plane=fitted.support_plane, cloud_m=sleeve)
    assert boxed.after and not any(region.pose.feasible for region in boxed.after)
