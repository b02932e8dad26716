"""The superquadric model: conversions, inside-outside function, normals, volume, sampling, mesh."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from affordgrasp.errors import InputError
from affordgrasp.geometry.superquadric import Superquadric

scales = st.tuples(*[st.floats(0.01, 0.15)] * 3)
exponents = st.tuples(*[st.floats(0.1, 2.0)] * 2)
seeds = st.integers(0, 2**31 - 1)


def _posed(scale, exps, seed) -> Superquadric:
    rng = np.random.default_rng(seed)
    return Superquadric(
        scale=scale,
        exponents=exps,
        rotation=Rotation.random(random_state=rng).as_matrix(),
        translation=rng.uniform(-0.5, 0.5, size=3),
    )


@given(scales, exponents, seeds)
def test_parameters_round_trip(scale, exps, seed):
    sq = _posed(scale, exps, seed)
    again = Superquadric.from_parameters(sq.parameters)
    np.testing.assert_allclose(again.rotation, sq.rotation, atol=1e-9)
    np.testing.assert_allclose(again.translation, sq.translation)
    np.testing.assert_allclose(again.scale, sq.scale)
    np.testing.assert_allclose(again.exponents, sq.exponents)


@given(scales, exponents, seeds)
def test_pose_round_trip_and_quaternion(scale, exps, seed):
    sq = _posed(scale, exps, seed)
    again = Superquadric.from_pose(sq.scale, sq.exponents, sq.obj2cloud)
    np.testing.assert_allclose(again.obj2cloud, sq.obj2cloud, atol=1e-12)
    q = sq.quaternion_xyzw
    assert q.shape == (4,) and np.isclose(np.linalg.norm(q), 1.0)
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), sq.rotation, atol=1e-9)


@given(scales, exponents, seeds)
def test_surface_samples_lie_on_the_surface(scale, exps, seed):
    sq = _posed(scale, exps, seed)
    points = sq.sample_surface(max(sq.scale) / 15)
    np.testing.assert_allclose(sq.inside_outside(points), 1.0, atol=1e-9)
    np.testing.assert_allclose(sq.radial_distance(points), 0.0, atol=1e-9)


@given(scales, exponents, seeds, st.floats(0.3, 3.0))
def test_inside_outside_and_radial_distance_along_rays(scale, exps, seed, factor):
    sq = _posed(scale, exps, seed)
    surface_obj, _ = sq.surface_grid(max(sq.scale) / 10)
    scaled = sq.cloud_from_obj(surface_obj * factor)
    f = sq.inside_outside(scaled)
    # Along a ray from the centre, F^e1 grows as the squared distance ratio.
    np.testing.assert_allclose(f ** sq.exponents[0], factor**2, rtol=1e-9)
    np.testing.assert_allclose(
        sq.radial_distance(scaled), (factor - 1) * np.linalg.norm(surface_obj, axis=1), rtol=1e-9, atol=1e-12
    )
    assert np.all(sq.contains(scaled) == (factor <= 1.0))


@given(scales, exponents, seeds)
def test_normals_match_finite_difference_gradient(scale, exps, seed):
    sq = _posed(scale, exps, seed)
    # Points strictly inside the octants: F is smooth there.
    rng = np.random.default_rng(seed)
    points_obj = rng.uniform(0.2, 1.2, size=(50, 3)) * rng.choice([-1, 1], size=(50, 3)) * sq.scale
    points = sq.cloud_from_obj(points_obj)
    h = 1e-7
    grad = np.stack(
        [(np.log(sq.inside_outside(points + h * e)) - np.log(sq.inside_outside(points - h * e))) / (2 * h) for e in np.eye(3)],
        axis=1,
    )
    expected = grad / np.linalg.norm(grad, axis=1, keepdims=True)
    np.testing.assert_allclose(sq.normals(points), expected, atol=1e-5)


def test_volume_closed_forms():
    sphere = Superquadric(scale=[0.1, 0.1, 0.1], exponents=[1.0, 1.0])
    assert np.isclose(sphere.volume, 4 / 3 * np.pi * 0.1**3)
    octahedron = Superquadric(scale=[0.1, 0.2, 0.3], exponents=[2.0, 2.0])
    assert np.isclose(octahedron.volume, 4 / 3 * 0.1 * 0.2 * 0.3)
    cylinder_like = Superquadric(scale=[0.05, 0.05, 0.1], exponents=[0.1, 1.0])
    assert 0.97 < cylinder_like.volume / (np.pi * 0.05**2 * 0.2) < 1.0


@given(scales, exponents, seeds)
def test_mesh_is_closed_and_encloses_the_volume(scale, exps, seed):
    sq = _posed(scale, exps, seed)
    mesh = sq.to_mesh()
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0  # outward normals
    assert abs(mesh.volume / sq.volume - 1) < 0.02


def _sampling_stats(sq: Superquadric, spacing: float, seed: int) -> tuple[float, float, float, float]:
    points = sq.sample_surface(spacing)
    np.testing.assert_allclose(sq.inside_outside(points), 1.0, atol=1e-9)
    gap = cKDTree(points).query(points, k=2)[0][:, 1] / spacing
    dense = sq.to_mesh(spacing / 3).sample(4000, seed=seed)
    far = cKDTree(points).query(dense)[0] / spacing
    return float(np.percentile(gap, 50)), float(np.percentile(gap, 5)), float(gap.max()), float(np.percentile(far, 99))


@given(st.tuples(*[st.floats(0.025, 0.15)] * 3), exponents, seeds)
def test_surface_sampling_is_near_equidistant(scale, exps, seed):
    sq = _posed(scale, exps, seed)
    median, low, high, hole = _sampling_stats(sq, float(max(sq.scale)) / 20, seed)
    # Little crowding on axis ratios up to 6 (parametric sampling at equal angles puts points
    # a hundred times closer near the edges of boxy shapes), and no holes: every surface point
    # lies within one spacing of a sample. Near-diamond profiles (e1 close to 2) leave their
    # largest gap at up to 1.6 spacings.
    assert median >= 0.45 and low >= 0.15 and high <= 1.6
    assert hole <= 1.0


def test_surface_sampling_of_needles_crowds_but_covers():
    # A 15:1:1 needle around its long axis: rings of the short profile crowd at the tips.
    sq = Superquadric(scale=[0.15, 0.01, 0.01], exponents=[1.0, 1.0])
    median, low, high, hole = _sampling_stats(sq, 0.0075, 0)
    assert median >= 0.25 and low >= 0.1 and high <= 1.5
    assert hole <= 1.0


def test_invalid_parameters_are_rejected():
    with pytest.raises(InputError, match="semi-axes"):
        Superquadric(scale=[0.1, -0.1, 0.1], exponents=[1, 1])
    with pytest.raises(InputError, match="exponents"):
        Superquadric(scale=[0.1, 0.1, 0.1], exponents=[0.05, 1])
    with pytest.raises(InputError, match="rotation"):
        Superquadric(scale=[0.1, 0.1, 0.1], exponents=[1, 1], rotation=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(InputError, match="scale as 3"):
        Superquadric(scale=[0.1, np.nan, 0.1], exponents=[1, 1])
    with pytest.raises(InputError, match="spacing"):
        Superquadric(scale=[0.1, 0.1, 0.1], exponents=[1, 1]).sample_surface(0.0)


def test_model_is_immutable():
    sq = Superquadric(scale=[0.1, 0.1, 0.1], exponents=[1, 1])
    with pytest.raises(ValueError):
        sq.scale[0] = 1.0
    with pytest.raises(AttributeError):
        sq.scale = np.ones(3)  # type: ignore[misc]
