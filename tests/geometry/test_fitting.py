"""Superquadric recovery: analytic Jacobian, recovery from known shapes, real meshes, bad input."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from affordgrasp import fit_superquadric
from affordgrasp.errors import DegenerateCloudError, InputError, UnitsError
from affordgrasp.evaluation.synthetic import random_superquadric, view_cloud, volumetric_iou
from affordgrasp.geometry._lm import DAMPING, levenberg_marquardt
from affordgrasp.geometry._residuals import Problem, Seen, distances, grid_points, residuals
from affordgrasp.geometry._states import States
from affordgrasp.geometry.fitting import FitOptions, SuperquadricFit, SuperquadricFitter
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.geometry.superquadric import Superquadric

seeds = st.integers(0, 2**31 - 1)


def _iou(a: Superquadric, b: Superquadric, seed: int = 0) -> float:
    return volumetric_iou(a, b, np.random.default_rng(seed), n_samples=100_000)


# ---------------------------------------------------------------------------- Jacobian
def _jacobian_case(seed: int):
    """A noisy cloud with outliers, and three random states about its object, from ``seed``."""
    rng = np.random.default_rng(seed)
    truth = random_superquadric(rng)
    cloud = view_cloud(truth, rng, n_points=150, noise=0.02, outliers=0.1)
    states = States(
        scale=rng.uniform(0.02, 0.12, size=(3, 3)),
        exps=rng.uniform(0.2, 1.9, size=(3, 2)),
        t=truth.translation + rng.normal(scale=0.01, size=(3, 3)),
        rot=Rotation.random(3, random_state=rng).as_matrix(),
    )
    return rng, truth, cloud, states


def _central_differences(states, problem, h: float) -> np.ndarray:
    """(S, rows, 11) central differences of the residuals in every parameter direction."""
    columns = []
    for k in range(11):
        step = np.zeros((states.size, 11))
        step[:, k] = h
        plus, _ = residuals(states.stepped(step, 10.0), problem, jacobian=False)
        minus, _ = residuals(states.stepped(-step, 10.0), problem, jacobian=False)
        columns.append((plus - minus) / (2 * h))
    return np.stack(columns, axis=-1)


def _assert_matches_differences(jac, states, problem, smooth) -> None:
    """The analytic Jacobian equals central differences on the rows marked ``smooth``, save
    those whose differences change with the step (too near a kink, such as the centre or an
    axis plane, for differences to check them)."""
    numeric = _central_differences(states, problem, 1e-7)
    scale = np.abs(numeric[smooth]).max(axis=0) + 1e-12
    steady = np.all(np.abs(numeric - _central_differences(states, problem, 1e-6)) / scale < 1e-6, axis=2)
    checked = smooth & steady
    assert checked.sum() > 0.95 * smooth.sum()
    assert np.all(np.abs(jac[checked] - numeric[checked]).max(axis=0) / scale < 1e-5)


@pytest.mark.parametrize("euclidean", [False, True])
@given(seed=seeds)
@settings(max_examples=10)
def test_analytic_jacobian_matches_finite_differences(euclidean, seed):
    rng, truth, cloud, states = _jacobian_case(seed)
    # Free-space points straddling the surfaces, so some constraints are active.
    free = truth.translation + rng.normal(scale=0.05, size=(60, 3))
    plane = SupportPlane(np.array([0.2, -0.3, 0.93]) / np.linalg.norm([0.2, -0.3, 0.93]), -0.1)
    observed = cloud.points_m[:60]
    seen = Seen.build(
        states, cKDTree(observed), observed, np.zeros(3), np.full(3, 0.5), np.full(3, 0.002)
    )
    problem = Problem(
        cloud.points_m, rng.uniform(0.2, 1.0, cloud.points_m.shape[0]), free, 0.7, euclidean, plane, 3.0, seen
    )
    jac = residuals(states, problem, jacobian=True)[1].transpose(0, 2, 1)  # (S, rows, 11)
    # Free-space residuals switch on and off at F = 1: skip the few that straddle it.
    g_plus = residuals(states, Problem(free, np.ones(60), np.empty((0, 3)), 0, True), jacobian=False)[0]
    smooth = np.ones(jac.shape[:2], dtype=bool)
    n_data, n_free = cloud.points_m.shape[0], free.shape[0]
    smooth[:, n_data : n_data + n_free] = np.abs(g_plus) > 1e-4
    # Visibility rows switch nearest neighbour or tolerance somewhere: skip those near a switch.
    samples = states.t[:, None, :] + grid_points(states)[0] @ states.rot.transpose(0, 2, 1)
    two_nearest = cKDTree(observed).query(samples.reshape(-1, 3), k=2)[0].reshape(3, -1, 2)
    clear = (two_nearest[..., 1] - two_nearest[..., 0] > 1e-4) & (np.abs(two_nearest[..., 0] - 0.002) > 1e-4)
    smooth[:, n_data + n_free + 1 :] = clear
    _assert_matches_differences(jac, states, problem, smooth)


@pytest.mark.parametrize("euclidean", [False, True])
@given(seed=seeds)
@settings(max_examples=10)
def test_analytic_jacobian_of_data_rows_alone_matches_finite_differences(euclidean, seed):
    # No free space, plane or visibility rows: how complete clouds are screened.
    rng, _, cloud, states = _jacobian_case(seed)
    problem = Problem(cloud.points_m, rng.uniform(0.2, 1.0, cloud.points_m.shape[0]), np.empty((0, 3)), 0.0,
                      euclidean)
    jac = residuals(states, problem, jacobian=True)[1].transpose(0, 2, 1)  # (S, rows, 11)
    _assert_matches_differences(jac, states, problem, np.ones(jac.shape[:2], dtype=bool))


# ---------------------------------------------------------------------------- recovery
@given(seed=seeds)
@settings(max_examples=15)
def test_full_view_recovery(seed):
    rng = np.random.default_rng(seed)
    truth = random_superquadric(rng)
    cloud = view_cloud(truth, rng, noise=0.0)
    fit = fit_superquadric(cloud.points_m, rng=np.random.default_rng(1))
    assert _iou(truth, fit) >= 0.97
    assert fit.residual_m < 3e-3 * truth.scale.max()
    assert fit.inliers.all()


@given(seed=seeds)
@settings(max_examples=12)
def test_full_view_recovery_with_noise_and_outliers(seed):
    rng = np.random.default_rng(seed)
    truth = random_superquadric(rng)
    cloud = view_cloud(truth, rng, noise=0.01, outliers=0.3)
    fit = fit_superquadric(cloud.points_m, rng=np.random.default_rng(1))
    assert _iou(truth, fit) >= 0.8  # the benchmark's success criterion


def test_em_stops_once_the_weights_settle():
    # Without outliers every point stays an inlier: a second round would only re-run LM from
    # where the first ended.
    rng = np.random.default_rng(4)
    truth = random_superquadric(rng)
    cloud = view_cloud(truth, rng, noise=0.01)
    early = fit_superquadric(cloud.points_m, rng=np.random.default_rng(1))
    every = fit_superquadric(cloud.points_m, options=FitOptions(em_tolerance=0.0), rng=np.random.default_rng(1))
    assert early.iterations < every.iterations
    assert _iou(truth, early) >= 0.98 and abs(_iou(truth, early) - _iou(truth, every)) < 0.005
    with pytest.raises(InputError, match="em_tolerance"):
        FitOptions(em_tolerance=-1.0)


def test_full_view_recovery_under_heavy_noise():
    # Noise of 5 % of the largest semi-axis is a quarter of the thinnest plates' thickness.
    rng = np.random.default_rng(3)
    ious = []
    for _ in range(20):
        truth = random_superquadric(rng)
        cloud = view_cloud(truth, rng, noise=0.05)
        ious.append(_iou(truth, fit_superquadric(cloud.points_m, rng=np.random.default_rng(1))))
    assert np.median(ious) >= 0.95
    assert np.mean(np.array(ious) >= 0.8) >= 0.85


@given(seed=seeds, offset=st.floats(-1.0, 1.0))
@settings(max_examples=25)
def test_euclidean_distance_is_exact_to_first_order(seed, offset):
    # Points moved off the surface along its normal by a small ``d`` are ``d`` away, however
    # oblique the surface is to the ray from the centre (where the radial distance is not).
    rng = np.random.default_rng(seed)
    truth = Superquadric(
        scale=rng.uniform(0.015, 0.15, 3), exponents=rng.uniform(0.3, 1.8, 2),
        rotation=Rotation.random(random_state=rng).as_matrix(), translation=rng.normal(scale=0.3, size=3),
    )
    surface = view_cloud(truth, rng, n_points=300).points_m
    d = offset * 1e-4 * truth.scale.min()
    moved = surface + d * truth.normals(surface)
    states = States(truth.scale[None], truth.exponents[None], truth.translation[None], truth.rotation[None])
    euclidean = distances(states, moved, "euclidean")[0]
    np.testing.assert_allclose(euclidean, d, rtol=0.05, atol=1e-12)


def test_outliers_are_told_from_surface_points():
    rng = np.random.default_rng(21)
    far_kept, surface_kept = [], []
    for _ in range(12):
        truth = random_superquadric(rng)
        cloud = view_cloud(truth, rng, noise=0.01, outliers=0.3)
        fit = fit_superquadric(cloud.points_m, rng=np.random.default_rng(1))
        distance = np.abs(truth.radial_distance(cloud.points_m))
        far_kept.append(fit.inliers[distance > 0.1 * truth.scale.max()].mean())
        surface_kept.append(fit.inliers[distance < 0.02 * truth.scale.max()].mean())  # two sigmas
    assert np.median(far_kept) < 0.02 and np.mean(far_kept) < 0.1
    assert np.median(surface_kept) > 0.97


def test_known_parameters_are_recovered():
    rng = np.random.default_rng(7)
    rotation = Rotation.random(random_state=rng).as_matrix()
    truth = Superquadric(scale=[0.03, 0.05, 0.08], exponents=[0.4, 1.0], rotation=rotation, translation=[0.1, -0.05, 0.6])
    cloud = view_cloud(truth, rng, n_points=2000, noise=0.005)
    fit = fit_superquadric(cloud.points_m, rng=np.random.default_rng(0))
    # z is the axis e1 shapes; x and y may swap (with a quarter turn about z).
    assert abs(fit.rotation[:, 2] @ truth.rotation[:, 2]) > 0.995
    assert fit.scale[2] == pytest.approx(0.08, rel=0.02)
    np.testing.assert_allclose(np.sort(fit.scale[:2]), [0.03, 0.05], rtol=0.03)
    np.testing.assert_allclose(fit.exponents, [0.4, 1.0], atol=0.06)
    np.testing.assert_allclose(fit.translation, truth.translation, atol=1e-3)
    assert isinstance(fit, SuperquadricFit) and fit.iterations > 0 and fit.time_s > 0
    np.testing.assert_allclose(Rotation.from_euler("ZYX", fit.euler_zyx).as_matrix(), fit.rotation, atol=1e-9)


def test_partial_views_use_the_viewpoint():
    # One batch of single views at 1 % noise, fitted with and without the camera position.
    rng = np.random.default_rng(11)
    with_view, without = [], []
    for _ in range(24):
        truth = random_superquadric(rng)
        cloud = view_cloud(truth, rng, partial=True, noise=0.01)
        with_view.append(_iou(truth, fit_superquadric(cloud.points_m, viewpoint_m=cloud.viewpoint_m)))
        without.append(_iou(truth, fit_superquadric(cloud.points_m)))
    assert np.median(with_view) >= 0.9
    assert np.mean(np.array(with_view) >= 0.8) >= 0.7
    assert np.mean(with_view) > np.mean(without) + 0.05


def test_support_plane_puts_the_model_on_the_table():
    rng = np.random.default_rng(5)
    # A box standing on the table z = 0, seen from above and in front; the table is not in the
    # cloud, and the box's back (-x) is unseen.
    truth = Superquadric(scale=[0.04, 0.06, 0.1], exponents=[0.2, 0.2], translation=[0.0, 0.0, 0.1])
    camera = np.array([0.5, 0.2, 0.5])
    points = view_cloud(truth, rng, n_points=1500).points_m
    seen = points[(np.einsum("ij,ij->i", truth.normals(points), camera - points) > 0) & (points[:, 2] > 0.005)]
    seen = seen + rng.normal(scale=1e-3, size=seen.shape)
    free = fit_superquadric(seen, viewpoint_m=camera)
    fit = fit_superquadric(seen, viewpoint_m=camera, support_plane=SupportPlane([0, 0, 1], 0.0))
    vertices = fit.to_mesh().vertices
    # It rests on the table: its lowest point touches z = 0, within the noise.
    assert abs(vertices[:, 2].min()) < 3e-3
    assert abs(vertices[:, 2].min()) < abs(free.to_mesh().vertices[:, 2].min()) + 1e-3
    # The seen extents (height, width along y) are right.
    np.testing.assert_allclose(vertices[:, 2].max(), 0.2, atol=5e-3)
    np.testing.assert_allclose(np.ptp(vertices[:, 1]), 0.12, atol=6e-3)
    # The camera-facing sides bound the depth too: what the camera would have seen is seen.
    assert _iou(truth, fit) >= 0.85


def test_only_parameters_pushed_through_their_bound_are_held():
    states = States(scale=np.array([[1e-4, 0.05, 0.3]]), exps=np.array([[0.1, 2.0]]),
                    t=np.zeros((1, 3)), rot=np.eye(3)[None])
    outward = np.array([[-1.0, -1.0, 1.0, -1.0, 1.0, -1, -1, -1, 1, 1, 1]])
    low, high = np.array([1e-4] * 3 + [0.1] * 2), np.array([0.3] * 3 + [2.0] * 2)
    held = states.blocked(outward, low, high)
    # The smallest semi-axis and the largest (at max_scale), e1 at its floor and e2 at its
    # ceiling; never the free semi-axis, the translation or the rotation.
    np.testing.assert_array_equal(held[0], [True, False, True, True, True] + [False] * 6)
    assert states.blocked(-outward, low, high) is None  # pulled back inside: all free


@pytest.mark.parametrize("seed", range(5))
def test_a_box_at_the_exponent_floor_converges_without_the_damping_growing(seed):
    # The exponents of a box sit on their lower bound. A step that still moves them is clipped
    # back, its linear model over-promises, and the damping would grow step after step.
    rng = np.random.default_rng(seed)
    truth = Superquadric(scale=[0.04, 0.03, 0.06], exponents=[0.1, 0.1],
                         rotation=Rotation.random(random_state=rng).as_matrix(), translation=[0.0, 0.1, 0.5])
    cloud = view_cloud(truth, rng, n_points=600, noise=0.003)
    start = States(truth.scale[None] * 1.2, truth.exponents[None].copy(), truth.translation[None] + 0.005,
                   truth.rotation[None])
    problem = Problem(cloud.points_m, np.ones(len(cloud.points_m)), np.zeros((0, 3)), 0.0)
    states, _, iterations, damping = levenberg_marquardt(start, problem, 40, 1e-6, 0.12)
    np.testing.assert_allclose(states.scale[0], truth.scale, rtol=2e-3)
    assert iterations <= 7
    assert damping[0] < 1e-2 * DAMPING.initial


def test_iterations_are_bounded_and_fits_repeat_exactly():
    rng = np.random.default_rng(3)
    cloud = view_cloud(random_superquadric(rng), rng, noise=0.05, outliers=0.3)
    options = FitOptions(max_iterations=5, screen_iterations=4, em_rounds=1)
    first = SuperquadricFitter(options=options, rng=np.random.default_rng(0)).fit(cloud.points_m).superquadric_
    again = SuperquadricFitter(options=options, rng=np.random.default_rng(0)).fit(cloud.points_m).superquadric_
    n_starts = 3 * len(options.twists_deg) * len(options.exponent_starts)
    bound = n_starts * options.screen_iterations + options.refine_starts * options.em_rounds * options.max_iterations
    assert first.iterations <= bound
    np.testing.assert_array_equal(first.parameters, again.parameters)


def test_large_clouds_are_subsampled_to_the_budget():
    rng = np.random.default_rng(4)
    truth = random_superquadric(rng)
    cloud = view_cloud(truth, rng, n_points=20_000, noise=0.005)
    fit = fit_superquadric(cloud.points_m, options=FitOptions(fit_points=800))
    assert fit.inliers.shape == (20_000,)
    assert _iou(truth, fit) >= 0.95


# ---------------------------------------------------------------------------- real meshes
def _pybullet_mesh(relative: str, scale: float) -> trimesh.Trimesh:
    spec = importlib.util.find_spec("pybullet_data")
    if spec is None or not spec.submodule_search_locations:
        pytest.skip("pybullet_data is not installed")
    mesh = trimesh.load(Path(spec.submodule_search_locations[0]) / relative, force="mesh")
    mesh.apply_scale(scale)
    return mesh


@pytest.mark.parametrize(
    ("relative", "scale"),
    [("objects/mug.obj", 1.0), ("duck.obj", 0.05), ("tray/tray_textured.obj", 0.5), ("soccerball.obj", 0.22)],
)
def test_real_meshes_are_fitted_closely(relative, scale):
    mesh = _pybullet_mesh(relative, scale)
    rng = np.random.default_rng(0)
    points, _ = trimesh.sample.sample_surface(mesh, 3000, seed=rng)
    fit = fit_superquadric(points, rng=np.random.default_rng(0))
    size = float(mesh.extents.max())
    # A superquadric cannot follow a mug's handle or a duck's beak, and these meshes have inner
    # walls a few millimetres inside the outer ones: it hugs the body between them.
    assert np.median(np.abs(fit.radial_distance(points))) < 0.06 * size
    assert fit.inliers.mean() > 0.75
    fitted_extent = np.ptp(fit.to_mesh().vertices, axis=0).max()
    assert 0.75 * size < fitted_extent < 1.2 * size


# ---------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("points", "error", "message"),
    [
        (np.empty((0, 3)), DegenerateCloudError, "at least"),
        (np.zeros((1, 3)), DegenerateCloudError, "at least"),
        (np.full((50, 3), np.nan), InputError, "finite"),
        (np.zeros((50, 2)), InputError, r"\(n, 3\)"),
        (np.column_stack([np.random.default_rng(0).random((50, 2)), np.zeros(50)]), DegenerateCloudError, "coplanar"),
        (np.random.default_rng(0).random((50, 3)) * 300.0, UnitsError, "millimetres"),
    ],
    ids=["empty", "single", "nan", "2d", "coplanar", "millimetres"],
)
def test_bad_clouds_raise_typed_errors(points, error, message):
    with pytest.raises(error, match=message):
        fit_superquadric(points)


def test_bad_viewpoint_and_plane_are_rejected():
    points = np.random.default_rng(0).normal(scale=0.05, size=(100, 3))
    with pytest.raises(InputError, match="viewpoint_m"):
        fit_superquadric(points, viewpoint_m=[0, 0])
    with pytest.raises(InputError, match="support_plane"):
        fit_superquadric(points, support_plane=[0, 0, 1])
    with pytest.raises(InputError, match="SupportPlane"):
        fit_superquadric(points, support_plane=([0, 0, 1], 0.0))
    with pytest.raises(InputError, match="non-zero"):
        fit_superquadric(points, support_plane=SupportPlane(np.zeros(3), 0.1))
    with pytest.raises(InputError, match="refine_distance"):
        FitOptions(refine_distance="euclid")


# ---------------------------------------------------------------------------- warm start
@settings(max_examples=8)
@given(seed=seeds, partial=st.booleans())
def test_a_warm_start_near_the_truth_refits_as_well_as_a_cold_fit(seed, partial):
    """The next frame of a tracked object: the last model, slightly off, is the only start."""
    rng = np.random.default_rng(seed)
    truth = random_superquadric(rng)
    cloud = view_cloud(truth, rng, n_points=2000, partial=partial, noise=0.01)
    viewpoint = cloud.viewpoint_m if partial else None
    # The previous frame's model: 2 mm and 1 degree off, 3 % larger.
    turn = Rotation.from_rotvec(np.deg2rad(1.0) * rng.normal(size=3) / np.sqrt(3)).as_matrix()
    start = Superquadric(truth.scale * 1.03, truth.exponents, turn @ truth.rotation,
                         truth.translation + 0.002 * rng.normal(size=3) / np.sqrt(3))
    options = FitOptions()
    warm = fit_superquadric(cloud.points_m, viewpoint, options=options, warm_start=start,
                            rng=np.random.default_rng(seed))
    cold = fit_superquadric(cloud.points_m, viewpoint, options=options, rng=np.random.default_rng(seed))
    assert warm.iterations <= options.warm_rounds * options.warm_iterations < cold.iterations
    assert _iou(warm, truth) >= min(_iou(cold, truth), 0.9) - 0.05
    assert warm.inliers.shape == (cloud.points_m.shape[0],)


def test_a_warm_fit_is_deterministic_for_a_seed():
    rng = np.random.default_rng(4)
    truth = random_superquadric(rng)
    cloud = view_cloud(truth, rng, n_points=3000, partial=True, noise=0.01)
    fits = [fit_superquadric(cloud.points_m, cloud.viewpoint_m, warm_start=truth, rng=np.random.default_rng(1))
            for _ in range(2)]
    np.testing.assert_array_equal(fits[0].scale, fits[1].scale)
    np.testing.assert_array_equal(fits[0].rotation, fits[1].rotation)


def test_a_warm_start_must_be_a_superquadric():
    points = view_cloud(random_superquadric(np.random.default_rng(0)), np.random.default_rng(0), n_points=200).points_m
    with pytest.raises(InputError, match="warm_start"):
        fit_superquadric(points, warm_start=[0.1, 0.1, 0.1])
    with pytest.raises(InputError, match="warm_iterations"):
        FitOptions(warm_iterations=0)
