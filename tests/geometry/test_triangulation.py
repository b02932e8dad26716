"""Grasp candidates: merging, Delaunay triangulation on face charts, circumcircle threshold."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import Delaunay, cKDTree
from scipy.spatial.transform import Rotation

from affordgrasp.errors import DegenerateCloudError, InputError, UnitsError
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.geometry.triangulation import (
    CandidateOptions,
    _delaunay_2d,
    _unique_rows,
    circumcircle_diameters,
    grasp_candidates,
)
from tests.geometry.strategies import superquadrics

MUG = Superquadric(scale=[0.04, 0.04, 0.05], exponents=[0.2, 1.0], translation=[0.1, -0.2, 0.7])


def observed_side(
    superquadric: Superquadric,
    n: int,
    noise_m: float,
    rng: np.random.Generator,
    *,
    pitch_m: float = 0.001,
) -> np.ndarray:
    """``n`` noisy points on the half of the surface facing +x of the object frame."""
    dense = superquadric.sample_surface(pitch_m)
    side = dense[superquadric.obj_from_cloud(dense)[:, 0] > 0]
    return side[rng.choice(len(side), n, replace=False)] + rng.normal(0.0, noise_m, (n, 3))


def test_circumcircle_diameters_of_known_triangles() -> None:
    s = 0.003
    points = np.array(
        [
            [0, 0, 0], [0.03, 0, 0], [0, 0.04, 0],  # right triangle, legs 3 and 4 cm
            [s, 0, 1], [0, 0, 1], [s / 2, s * np.sqrt(3) / 2, 1],  # equilateral, side s
            [2, 0, 0],  # collinear with the first two
        ],
        dtype=float,
    )
    diameters = circumcircle_diameters(points, [[0, 1, 2], [3, 4, 5], [0, 1, 6]])
    assert diameters[0] == pytest.approx(0.05)  # right triangle: the hypotenuse is a diameter
    assert diameters[1] == pytest.approx(2 * s / np.sqrt(3))
    assert diameters[2] == np.inf  # collinear


def test_model_only_candidates_are_the_surface_samples() -> None:
    candidates = grasp_candidates(MUG)
    samples = MUG.sample_surface(CandidateOptions().spacing_m)
    assert candidates.from_model.all()
    assert len(candidates) == len(samples)
    assert np.abs(MUG.radial_distance(candidates.points_m)).max() < 1e-9
    assert cKDTree(samples).query(candidates.points_m)[0].max() == 0.0


def test_observed_points_near_the_surface_are_merged_and_far_ones_dropped() -> None:
    rng = np.random.default_rng(0)
    near = observed_side(MUG, 300, 0.001, rng)
    far = MUG.translation + rng.normal(0.0, 1.0, (50, 3)) * 0.2
    far = far[np.abs(MUG.radial_distance(far)) > 0.02]
    candidates = grasp_candidates(MUG, np.concatenate([near, far]))
    merged = candidates.points_m[~candidates.from_model]
    kept_near = near[np.abs(MUG.radial_distance(near)) <= CandidateOptions().surface_tolerance_m]
    assert len(merged) == len(kept_near) > 250
    assert cKDTree(kept_near).query(merged)[0].max() == 0.0
    assert cKDTree(far).query(merged)[0].min() > 0.01


def test_kept_triangles_pass_the_threshold_and_index_the_points() -> None:
    rng = np.random.default_rng(1)
    candidates = grasp_candidates(MUG, observed_side(MUG, 1000, 0.001, rng))
    assert candidates.triangles.min() == 0
    assert candidates.triangles.max() == len(candidates) - 1
    used = np.zeros(len(candidates), dtype=bool)
    used[candidates.triangles.ravel()] = True
    assert used.all()  # every candidate is a vertex of a kept triangle
    diameters = circumcircle_diameters(candidates.points_m, candidates.triangles)
    assert diameters.max() <= candidates.diameter_threshold_m


def test_a_larger_threshold_keeps_at_least_as_many_candidates() -> None:
    rng = np.random.default_rng(2)
    observed = observed_side(MUG, 1000, 0.002, rng)
    counts = [
        len(grasp_candidates(MUG, observed, options=CandidateOptions(diameter_threshold_m=t)))
        for t in (0.0005, 0.003, 0.004, 0.006, 0.008, 0.05)
    ]
    assert counts == sorted(counts)
    assert counts[0] == 0  # model triangles measure over a spacing across
    assert counts[-1] > counts[1]


def test_every_sample_is_kept_and_triangles_join_neighbours() -> None:
    rng = np.random.default_rng(3)
    observed = observed_side(MUG, 500, 0.001, rng)
    spacing = CandidateOptions().spacing_m
    everything = grasp_candidates(MUG, observed, options=CandidateOptions(diameter_threshold_m=10.0))
    # Every point is in a chart ...
    assert len(everything) == len(MUG.sample_surface(spacing)) + len(observed)
    kept = grasp_candidates(MUG, observed)
    assert len(kept) == len(everything)  # ... and has a small triangle.
    corners = kept.points_m[kept.triangles]
    edges = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2)
    assert np.median(edges) < 1.2 * spacing
    # Each triangle once, its corners in ascending order.
    assert len(np.unique(kept.triangles, axis=0)) == len(kept.triangles)
    assert np.all(np.diff(kept.triangles, axis=1) > 0)


@settings(max_examples=50, deadline=None)
@given(n=st.integers(3, 40), m=st.integers(1, 200), seed=st.integers(0, 2**32 - 1))
def test_unique_rows_matches_a_sorted_row_wise_unique(n: int, m: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    # Distinct corners per row, some rows repeated in another corner order.
    rows = np.array([rng.choice(n, 3, replace=False) for _ in range(m)])
    repeated = rng.permuted(rows[rng.integers(0, m, size=m // 2)], axis=1)
    triangles = np.concatenate([rows, repeated])
    np.testing.assert_array_equal(_unique_rows(triangles), np.unique(np.sort(triangles, axis=1), axis=0))


@settings(max_examples=40, deadline=None)
@given(n=st.integers(3, 300), seed=st.integers(0, 2**32 - 1))
def test_chart_delaunay_matches_qhull_in_general_position(n: int, seed: int) -> None:
    """Random points are in general position (no four co-circular), where the Delaunay
    triangulation is unique: both libraries must give the same triangles."""
    xy = np.random.default_rng(seed).uniform(-0.05, 0.05, (n, 2))
    ours = np.sort(_delaunay_2d(xy), axis=1)
    theirs = np.sort(Delaunay(xy).simplices, axis=1)
    np.testing.assert_array_equal(_unique_rows(ours), _unique_rows(theirs))
    assert len(ours) == len(theirs)


def test_chart_delaunay_of_collinear_or_coincident_points() -> None:
    line = np.column_stack([np.linspace(0.0, 0.1, 7), np.linspace(0.0, 0.05, 7)])
    assert _delaunay_2d(line).shape == (0, 3)
    square = np.array([[0.0, 0.0], [0.01, 0.0], [0.01, 0.01], [0.0, 0.01]])
    doubled = np.concatenate([square, square[[2, 0]]])
    triangles = _delaunay_2d(doubled)
    assert triangles.shape == (2, 3)
    assert set(triangles.ravel()) == {0, 1, 2, 3}  # the first of each pair is triangulated


def test_a_chart_the_triangulator_refuses_is_a_degenerate_cloud(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(xy: np.ndarray) -> np.ndarray:
        raise RuntimeError("refused")

    monkeypatch.setattr("affordgrasp.geometry.triangulation._cdt_triangles", refuse)
    with pytest.raises(DegenerateCloudError, match="could not triangulate a candidate chart of 5 points: refused"):
        _delaunay_2d(np.random.default_rng(0).uniform(size=(5, 2)))


def test_repeated_observed_points_give_the_same_candidates() -> None:
    rng = np.random.default_rng(5)
    observed = observed_side(MUG, 600, 0.001, rng)
    once = grasp_candidates(MUG, observed)
    twice = grasp_candidates(MUG, np.concatenate([observed, observed[::3]]))
    np.testing.assert_array_equal(np.unique(twice.points_m, axis=0), np.unique(once.points_m, axis=0))
    assert circumcircle_diameters(twice.points_m, twice.triangles).max() <= twice.diameter_threshold_m


def test_long_thin_boxes_keep_their_samples() -> None:
    """Flat sides project onto their chart without distortion, so no sliver loses them."""
    for scale in ([0.015, 0.015, 0.15], [0.15, 0.015, 0.015], [0.02, 0.01, 0.12]):
        rotation = Rotation.random(random_state=0).as_matrix()
        box = Superquadric(scale=scale, exponents=[0.1, 0.1], rotation=rotation)
        assert len(grasp_candidates(box)) == len(box.sample_surface(CandidateOptions().spacing_m))


@settings(max_examples=25, deadline=None)
@given(superquadrics(), st.integers(0, 2**32 - 1))
def test_candidates_of_random_superquadrics(superquadric: Superquadric, seed: int) -> None:
    rng = np.random.default_rng(seed)
    spacing = max(0.003, float(superquadric.scale.max()) / 25)
    options = CandidateOptions(spacing_m=spacing, diameter_threshold_m=4 * spacing)
    observed = observed_side(superquadric, 200, 0.0005, rng, pitch_m=spacing / 2)
    candidates = grasp_candidates(superquadric, observed, options=options)
    model = candidates.points_m[candidates.from_model]
    assert np.abs(superquadric.radial_distance(model)).max() < 1e-9
    assert np.abs(superquadric.radial_distance(candidates.points_m)).max() <= options.surface_tolerance_m
    assert circumcircle_diameters(candidates.points_m, candidates.triangles).max() <= 4 * spacing
    assert len(model) == len(superquadric.sample_surface(spacing))  # every sample has a small triangle


def test_a_rim_tighter_than_the_spacing_keeps_its_samples() -> None:
    """The rim of a thin plate bends within 2 mm: its neighbours are in other charts."""
    plate = Superquadric(scale=[0.125, 0.125, 0.0156], exponents=[1.0, 1.0])
    options = CandidateOptions(spacing_m=0.005, diameter_threshold_m=0.02)
    candidates = grasp_candidates(plate, options=options)
    assert len(candidates) == len(plate.sample_surface(options.spacing_m))
    rim = np.abs(plate.obj_from_cloud(candidates.points_m)[:, 2]) < 0.002
    assert rim.sum() > 100


def test_candidates_are_rotation_equivariant() -> None:
    rng = np.random.default_rng(4)
    observed = observed_side(MUG, 800, 0.001, rng)
    rotation = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    shift = np.array([0.2, 0.1, -0.3])
    moved = Superquadric(
        scale=MUG.scale,
        exponents=MUG.exponents,
        rotation=rotation @ MUG.rotation,
        translation=rotation @ MUG.translation + shift,
    )
    before = grasp_candidates(MUG, observed)
    after = grasp_candidates(moved, observed @ rotation.T + shift)
    assert len(before) == len(after)
    distance, index = cKDTree(after.points_m).query(before.points_m @ rotation.T + shift)
    assert distance.max() < 1e-9
    assert np.array_equal(after.from_model[index], before.from_model)


@pytest.mark.parametrize(
    "observed",
    [
        np.full((4, 3), np.nan),
        np.zeros((5, 2)),
        np.zeros((2, 3, 3)),
        [[0.0, 0.0, np.inf]],
        [["a", "b", "c"]],
    ],
    ids=["nan", "two-columns", "three-dimensional", "inf", "text"],
)
def test_bad_observed_points_raise(observed) -> None:
    with pytest.raises(InputError, match="expected"):
        grasp_candidates(MUG, observed)


def test_empty_observed_points_are_accepted() -> None:
    assert len(grasp_candidates(MUG, np.empty((0, 3)))) == len(grasp_candidates(MUG, None))


def test_spacing_in_millimetres_is_a_units_error() -> None:
    with pytest.raises(UnitsError, match="millimetres"):
        grasp_candidates(MUG, options=CandidateOptions(spacing_m=3.0))
    with pytest.raises(UnitsError, match="model samples"):
        grasp_candidates(MUG, options=CandidateOptions(spacing_m=1e-5))


@pytest.mark.parametrize("field", ["spacing_m", "surface_tolerance_m", "diameter_threshold_m"])
@pytest.mark.parametrize("value", [0.0, -0.001, float("nan"), "3"])
def test_bad_options_raise(field: str, value) -> None:
    with pytest.raises(InputError, match=field):
        CandidateOptions(**{field: value})
