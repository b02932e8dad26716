"""Grasp regions: the density rule, connectivity clustering, scores, equivariance."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from affordgrasp.errors import InputError
from affordgrasp.geometry.regions import RegionOptions, candidate_density, find_regions
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.geometry.triangulation import CandidateOptions, GraspCandidates, grasp_candidates

MUG = Superquadric(scale=[0.04, 0.04, 0.05], exponents=[0.2, 1.0], translation=[0.1, -0.2, 0.7])
BALL = Superquadric(scale=[0.05, 0.05, 0.05], exponents=[1.0, 1.0])


def as_candidates(points_m: np.ndarray) -> GraspCandidates:
    points = np.asarray(points_m, dtype=float)
    return GraspCandidates(
        points_m=points,
        from_model=np.zeros(len(points), dtype=bool),
        triangles=np.zeros((0, 3), dtype=np.int64),
        diameter_threshold_m=0.01,
    )


def blob(center_m, n: int, radius_m: float, rng: np.random.Generator) -> np.ndarray:
    """``n`` points uniformly in a ball; all pairwise distances below ``2 * radius_m``."""
    directions = rng.normal(size=(n, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return np.asarray(center_m) + directions * radius_m * rng.random((n, 1)) ** (1 / 3)


def observed_side(superquadric: Superquadric, n: int, rng: np.random.Generator) -> np.ndarray:
    dense = superquadric.sample_surface(0.001)
    side = dense[superquadric.obj_from_cloud(dense)[:, 0] > 0]
    return side[rng.choice(len(side), n, replace=False)] + rng.normal(0.0, 0.0005, (n, 3))


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 300), st.floats(0.001, 0.05), st.integers(0, 2**32 - 1))
def test_density_counts_the_ball_including_the_point(n: int, diameter: float, seed: int) -> None:
    points = np.random.default_rng(seed).random((n, 3)) * 0.05
    distances = np.linalg.norm(points[:, None] - points[None], axis=2)
    expected = (distances <= diameter / 2).sum(axis=1)
    assert np.array_equal(candidate_density(points, diameter_m=diameter), expected)


def test_the_rule_needs_more_than_min_points() -> None:
    rng = np.random.default_rng(0)
    sixteen = blob([0, 0, 0], 16, 0.0024, rng)  # every pair closer than 5 mm
    assert len(find_regions(as_candidates(sixteen))) == 1
    assert find_regions(as_candidates(sixteen[:15])) == ()
    region = find_regions(as_candidates(sixteen))[0]
    assert region.n_points == 16
    assert region.mean_density == 16
    np.testing.assert_allclose(region.centroid_m, sixteen.mean(axis=0))


def test_link_radius_separates_or_joins_patches() -> None:
    rng = np.random.default_rng(1)
    points = np.concatenate([blob([0, 0, 0], 40, 0.002, rng), blob([0.02, 0, 0], 20, 0.002, rng)])
    apart = find_regions(as_candidates(points))
    assert [r.n_points for r in apart] == [40, 20]
    joined = find_regions(as_candidates(points), options=RegionOptions(link_radius_m=0.03))
    assert [r.n_points for r in joined] == [60]


def test_regions_partition_the_dense_candidates_and_scores_follow_the_formula() -> None:
    rng = np.random.default_rng(2)
    dense = MUG.sample_surface(0.001)
    patch = dense[np.linalg.norm(dense - MUG.cloud_from_obj([[-0.04, 0.0, 0.0]]), axis=1) < 0.012]
    observed = np.concatenate([observed_side(MUG, 3000, rng), patch])  # the seen side and a patch behind
    candidates = grasp_candidates(MUG, observed)
    options = RegionOptions()
    regions = find_regions(candidates, options=options)
    assert len(regions) >= 2
    density = candidate_density(candidates.points_m, diameter_m=options.diameter_m)
    dense = np.flatnonzero(density > options.min_points)
    members = np.concatenate([r.point_indices for r in regions])
    assert np.array_equal(np.sort(members), dense)  # disjoint and complete
    for region in regions:
        assert region.n_points == len(region.point_indices)
        assert np.all(np.diff(region.point_indices) > 0)
        members = candidates.points_m[region.point_indices]
        np.testing.assert_allclose(region.centroid_m, members.mean(axis=0))
        nearest = members[np.argmin(np.linalg.norm(members - region.centroid_m, axis=1))]
        np.testing.assert_array_equal(region.anchor_m, nearest)
        mean_density = density[region.point_indices].mean()
        assert region.mean_density == pytest.approx(mean_density)
        expected = region.n_points / len(dense) * mean_density / density.max()
        assert region.score == pytest.approx(expected)
        assert 0 < region.score <= 1
    scores = [r.score for r in regions]
    assert scores == sorted(scores, reverse=True)


def test_a_mug_gets_regions_and_a_sparse_sampling_gets_none() -> None:
    rng = np.random.default_rng(6)
    seen = observed_side(MUG, 3000, rng)
    regions = find_regions(grasp_candidates(MUG, seen))
    assert regions
    centroid_obj = MUG.obj_from_cloud(regions[0].centroid_m[None])[0]
    assert centroid_obj[0] > 0.01  # the best region is on the side the camera saw
    sparse = CandidateOptions(spacing_m=0.005)
    assert find_regions(grasp_candidates(MUG, seen[:300], options=sparse)) == ()
    assert find_regions(grasp_candidates(BALL)) == ()  # smooth, about 8 samples per disc


def test_observed_points_make_the_seen_side_dense() -> None:
    rng = np.random.default_rng(3)
    seen = observed_side(BALL, 4000, rng)
    regions = find_regions(grasp_candidates(BALL, seen))
    assert regions
    centroid_obj = BALL.obj_from_cloud(regions[0].centroid_m[None])[0]
    assert centroid_obj[0] > 0.02  # on the +x side, where the camera saw the ball


def test_thresholds_change_the_dense_set_in_the_documented_direction() -> None:
    rng = np.random.default_rng(4)
    candidates = grasp_candidates(MUG, observed_side(MUG, 1500, rng))

    def n_dense(**kwargs) -> int:
        return sum(r.n_points for r in find_regions(candidates, options=RegionOptions(**kwargs)))

    by_count = [n_dense(min_points=k) for k in (5, 10, 15, 20, 30)]
    assert by_count == sorted(by_count, reverse=True) and by_count[0] > by_count[-1]
    by_size = [n_dense(diameter_m=d) for d in (0.006, 0.008, 0.010, 0.014)]
    assert by_size == sorted(by_size) and by_size[0] < by_size[-1]


@pytest.mark.parametrize(
    "rotvec", [[0.0, 0.0, 0.0], [0.4, -1.2, 2.0], [np.pi, 0.0, 0.0], [-0.7, 0.3, 0.1]]
)
def test_regions_are_rotation_equivariant(rotvec) -> None:
    rng = np.random.default_rng(5)
    observed = observed_side(MUG, 2000, rng)
    rotation = Rotation.from_rotvec(rotvec).as_matrix()
    shift = np.array([-0.3, 0.5, 0.2])
    moved = Superquadric(
        scale=MUG.scale,
        exponents=MUG.exponents,
        rotation=rotation @ MUG.rotation,
        translation=rotation @ MUG.translation + shift,
    )
    before = find_regions(grasp_candidates(MUG, observed))
    after = find_regions(grasp_candidates(moved, observed @ rotation.T + shift))
    assert [r.n_points for r in after] == [r.n_points for r in before]
    np.testing.assert_allclose([r.score for r in after], [r.score for r in before], rtol=1e-12)
    np.testing.assert_allclose(
        [r.centroid_m for r in after], [r.centroid_m @ rotation.T + shift for r in before], atol=1e-9
    )


def test_no_candidates_no_regions() -> None:
    assert find_regions(as_candidates(np.empty((0, 3)))) == ()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"diameter_m": 0.0},
        {"diameter_m": -1.0},
        {"link_radius_m": float("nan")},
        {"min_points": -1},
        {"min_points": 1.5},
    ],
)
def test_bad_options_raise(kwargs) -> None:
    with pytest.raises(InputError, match=next(iter(kwargs))):
        RegionOptions(**kwargs)
