"""Stage-1 pre-processing: support plane, units, outliers, voxel budget, bad input."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tests.preprocess.scenes import OBJECT, TABLE, object_on_table
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from affordgrasp.errors import DegenerateCloudError, InputError, UnitsError
from affordgrasp._checks import check_cloud
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.preprocess import PreprocessOptions, preprocess
from affordgrasp.preprocess.steps import _ransac_draws

KEEP_ALL = PreprocessOptions(max_points=None)
STEP_NAMES = ["finite", "units", "support_plane", "outliers", "voxel"]


def _kept(original: np.ndarray, result: np.ndarray) -> np.ndarray:
    """(n,) bool: which original points survive (without voxels, outputs are a subset)."""
    distance, index = cKDTree(original).query(result)
    assert distance.max(initial=0.0) == 0.0
    kept = np.zeros(len(original), dtype=bool)
    kept[index] = True
    return kept


def _blob(rng: np.random.Generator, n: int, scale: float = 0.05) -> np.ndarray:
    return rng.normal(scale=scale, size=(n, 3)) + [0.0, 0.0, 0.7]


# --------------------------------------------------------------------------- support plane


@settings(max_examples=25, deadline=None)
@given(
    shape=st.sampled_from(["box", "sphere"]),
    tilt_deg=st.floats(15.0, 65.0),
    roll_rad=st.floats(0.0, 2 * np.pi),
    distance_m=st.floats(0.5, 1.2),
    size_m=st.floats(0.08, 0.2),
    seed=st.integers(0, 2**32 - 1),
)
def test_support_plane_found_and_object_kept(shape, tilt_deg, roll_rad, distance_m, size_m, seed):
    scene = object_on_table(
        np.random.default_rng(seed), shape=shape, tilt_rad=np.radians(tilt_deg), roll_rad=roll_rad,
        distance_m=distance_m, size_m=size_m, density_per_m2=100_000.0,
    )
    result = preprocess(scene.points_m, options=KEEP_ALL, rng=np.random.default_rng(seed))
    plane = result.support_plane
    assert plane is not None
    angle_deg = np.degrees(np.arccos(np.clip(plane.normal @ scene.normal, -1.0, 1.0)))
    assert angle_deg < 2.0
    assert abs(plane.offset_m - scene.offset_m) < 0.002
    kept = _kept(scene.points_m, result.points_m)
    assert kept[scene.label == OBJECT].mean() >= 0.95
    assert kept[scene.label == TABLE].mean() <= 0.01


@settings(max_examples=15, deadline=None)
@given(tilt_deg=st.floats(5.0, 70.0), roll_rad=st.floats(0.0, 2 * np.pi), seed=st.integers(0, 2**32 - 1))
def test_box_without_table_keeps_its_top_face(tilt_deg, roll_rad, seed):
    scene = object_on_table(
        np.random.default_rng(seed), with_table=False, tilt_rad=np.radians(tilt_deg), roll_rad=roll_rad,
        density_per_m2=400_000.0,
    )
    assert scene.top_face.mean() > 0.2  # large enough to be a plane candidate
    result = preprocess(scene.points_m, options=KEEP_ALL, rng=np.random.default_rng(seed))
    assert result.support_plane is None
    assert result.steps[2].detail.startswith("no support plane")
    kept = _kept(scene.points_m, result.points_m)
    assert kept[scene.top_face].mean() >= 0.95
    assert kept[scene.label == OBJECT].mean() >= 0.95


def test_plane_search_stops_once_the_table_is_certain():
    scene = object_on_table(np.random.default_rng(3), density_per_m2=100_000.0, table_half_m=0.12)
    tried = {}
    for confidence in (0.999, 1 - 1e-12):
        result = preprocess(scene.points_m, options=replace(KEEP_ALL, ransac_confidence=confidence),
                            rng=np.random.default_rng(0))
        assert np.degrees(np.arccos(min(1.0, result.support_plane.normal @ scene.normal))) < 1.0
        assert abs(result.support_plane.offset_m - scene.offset_m) < 0.001
        count = re.fullmatch(r".*\((\d+) of \d+ hypotheses\)", result.steps[2].detail)
        tried[confidence] = int(count.group(1))
    # The table holds most points: the first batch settles it; near-certainty takes a few more.
    assert tried[0.999] == 64
    assert 64 < tried[1 - 1e-12] < 1000


def test_plane_search_without_a_plane_tries_every_hypothesis():
    result = preprocess(_blob(np.random.default_rng(0), 2000), options=KEEP_ALL, rng=np.random.default_rng(0))
    assert result.support_plane is None
    # Every hypothesis but those from collinear triplets (no plane) is tried.
    tried, drawn = re.fullmatch(r".*\((\d+) of (\d+) hypotheses\)", result.steps[2].detail).groups()
    assert tried == drawn and 990 <= int(drawn) <= 1000


def test_collinear_cloud_has_no_plane_and_is_refused():
    line = np.outer(np.linspace(0.0, 0.12, 100), [1.0, 0.0, 0.0]) + [0.0, 0.0, 0.7]
    with pytest.raises(DegenerateCloudError, match="points are collinear"):
        preprocess(line, rng=np.random.default_rng(0))
    kept = preprocess(line, options=replace(KEEP_ALL, require_volume=False), rng=np.random.default_rng(0))
    assert kept.support_plane is None
    assert kept.steps[2].detail == "no support plane: all 1000 point triplets drawn are collinear"


def test_ransac_bound():
    # log(1 - 0.999) / log(1 - 0.5^3): a plane with half the points, at 99.9 % confidence.
    assert _ransac_draws(0.5, 0.999) == pytest.approx(51.73, abs=0.01)
    assert _ransac_draws(0.2, 0.999) > _ransac_draws(0.5, 0.999) > _ransac_draws(0.5, 0.99)
    assert _ransac_draws(1.0, 0.999) == 1.0
    assert _ransac_draws(0.0, 0.999) == np.inf


def test_plane_normal_points_towards_the_viewpoint_and_object():
    scene = object_on_table(np.random.default_rng(5), density_per_m2=100_000.0)
    result = preprocess(scene.points_m, rng=np.random.default_rng(5))
    plane = result.support_plane
    assert plane.signed_distance(np.zeros(3)) > 0  # the camera at the origin
    assert np.all(plane.signed_distance(result.points_m) >= PreprocessOptions().plane_distance_m)
    # A viewpoint given explicitly: the same scene seen from a camera displaced along the normal.
    shift = np.array([0.3, -0.2, 0.1])
    moved = preprocess(scene.points_m + shift, viewpoint=shift, rng=np.random.default_rng(5))
    np.testing.assert_allclose(moved.support_plane.normal, plane.normal, atol=1e-3)


def test_plane_removal_is_deterministic_for_a_given_rng():
    scene = object_on_table(np.random.default_rng(11), density_per_m2=100_000.0)
    first = preprocess(scene.points_m, rng=np.random.default_rng(3))
    second = preprocess(scene.points_m, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(first.points_m, second.points_m)
    np.testing.assert_array_equal(first.support_plane.normal, second.support_plane.normal)
    assert first.steps == second.steps


def test_small_plane_is_not_a_support():
    rng = np.random.default_rng(2)
    blob = _blob(rng, 3000)
    patch = np.column_stack([rng.uniform(-0.1, 0.1, (300, 2)), np.full(300, 0.8)])  # 9 % of points
    result = preprocess(np.vstack([blob, patch]), options=KEEP_ALL, rng=rng)
    assert result.support_plane is None
    assert "the largest plane holds" in result.steps[2].detail


def test_plane_step_can_be_disabled():
    scene = object_on_table(np.random.default_rng(4), density_per_m2=50_000.0)
    options = PreprocessOptions(remove_plane=False, remove_outliers=False, max_points=None)
    result = preprocess(scene.points_m, options=options, rng=np.random.default_rng(0))
    assert result.support_plane is None
    assert len(result.points_m) == len(scene.points_m)
    assert [s.detail for s in result.steps[2:]] == ["disabled"] * 3


def test_support_plane_value_object():
    plane = SupportPlane(normal=[0.0, 0.0, 2.0], offset_m=-1.0)
    np.testing.assert_array_equal(plane.normal, [0.0, 0.0, 1.0])
    assert plane.offset_m == -0.5
    np.testing.assert_allclose(plane.signed_distance([[0, 0, 1.5], [1, 1, 0]]), [1.0, -0.5])
    with pytest.raises(InputError, match="non-zero"):
        SupportPlane(normal=[0.0, 0.0, 0.0], offset_m=0.0)


# --------------------------------------------------------------------------- units


def test_millimetres_detected_and_scaled():
    scene = object_on_table(np.random.default_rng(8), density_per_m2=100_000.0)
    metres = preprocess(scene.points_m, rng=np.random.default_rng(1))
    millimetres = preprocess(scene.points_m * 1000.0, rng=np.random.default_rng(1))
    assert millimetres.units_scale == 0.001
    assert "millimetres" in millimetres.steps[1].detail
    assert metres.units_scale == 1.0
    np.testing.assert_allclose(millimetres.support_plane.normal, metres.support_plane.normal, atol=1e-6)
    assert abs(millimetres.support_plane.offset_m - metres.support_plane.offset_m) < 1e-6
    options = PreprocessOptions(units="mm")
    explicit = preprocess(scene.points_m * 1000.0, options=options, rng=np.random.default_rng(1))
    assert explicit.units_scale == 0.001


@settings(max_examples=40, deadline=None)
@given(extent_m=st.floats(0.011, 1.5), unit=st.sampled_from(["m", "mm"]), seed=st.integers(0, 2**16))
def test_auto_units_tell_metres_from_millimetres_for_household_objects(extent_m, unit, seed):
    rng = np.random.default_rng(seed)
    points = rng.uniform(0.0, extent_m, size=(400, 3)) / {"m": 1.0, "mm": 0.001}[unit]
    options = PreprocessOptions(remove_plane=False, remove_outliers=False)
    result = preprocess(points, options=options, rng=rng)
    assert result.units_scale == {"m": 1.0, "mm": 0.001}[unit]
    assert np.ptp(result.points_m, axis=0).max() == pytest.approx(extent_m, rel=0.05)


def test_centimetres_detected_when_neither_metres_nor_millimetres_fit():
    points = np.random.default_rng(0).uniform(0.0, 6.0, size=(500, 3))  # 6 units: a 6 cm object
    result = preprocess(points, options=PreprocessOptions(remove_plane=False), rng=np.random.default_rng(0))
    assert result.units_scale == 0.01


def test_millimetres_given_as_metres_raise_units_error():
    points = np.random.default_rng(0).uniform(0.0, 300.0, size=(500, 3))
    pattern = r"cloud spans 29\d units.*looks like millimetres: pass units='mm' or 'auto'"
    with pytest.raises(UnitsError, match=pattern):
        preprocess(points, options=PreprocessOptions(units="m"), rng=np.random.default_rng(0))
    with pytest.raises(UnitsError, match="looks like metres"):
        preprocess(points / 1000.0, options=PreprocessOptions(units="mm"), rng=np.random.default_rng(0))
    with pytest.raises(UnitsError, match="pass units explicitly"):
        preprocess(points * 1e4, rng=np.random.default_rng(0))


# --------------------------------------------------------------------------- outliers and voxels


def test_isolated_points_are_removed_as_outliers():
    rng = np.random.default_rng(1)
    blob = _blob(rng, 2000)
    strays = np.array([[0.5, 0.5, 0.2], [-0.4, 0.3, 1.1], [0.3, -0.5, 0.9]])
    result = preprocess(np.vstack([blob, strays]), options=KEEP_ALL, rng=rng)
    kept = _kept(np.vstack([blob, strays]), result.points_m)
    assert not kept[-3:].any()
    assert kept[:-3].mean() > 0.95


@settings(max_examples=30, deadline=None)
@given(n=st.integers(200, 6000), budget=st.integers(50, 3000), flat=st.booleans(), seed=st.integers(0, 2**16))
def test_voxel_budget_respected_and_deterministic(n, budget, flat, seed):
    rng = np.random.default_rng(seed)
    points = _blob(rng, n)
    if flat:  # a thin curved sheet, as single-view clouds are
        points[:, 2] = 0.7 + 0.1 * np.sin(10 * points[:, 0])
    colors = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    options = PreprocessOptions(remove_plane=False, remove_outliers=False, max_points=budget)
    first = preprocess(points, colors_rgb=colors, options=options, rng=np.random.default_rng(0))
    second = preprocess(points, colors_rgb=colors, options=options, rng=np.random.default_rng(99))
    assert len(first.points_m) <= budget
    if n > budget:
        assert len(first.points_m) >= 0.5 * budget  # the voxel is not needlessly coarse
        assert first.steps[-1].detail.startswith("voxel ")
    else:
        np.testing.assert_array_equal(first.points_m, points)
    np.testing.assert_array_equal(first.points_m, second.points_m)
    np.testing.assert_array_equal(first.colors_rgb, second.colors_rgb)
    assert first.colors_rgb.shape == (len(first.points_m), 3)


def test_voxel_centroids_and_color_averages():
    rng = np.random.default_rng(0)
    red = rng.normal(scale=1e-3, size=(50, 3)) + [0.0, 0.0, 0.5]
    blue = rng.normal(scale=1e-3, size=(50, 3)) + [0.1, 0.05, 0.55]
    colors = np.vstack([np.tile([[250, 10, 0]], (25, 1)), np.tile([[240, 0, 0]], (25, 1)),
                        np.tile([[0, 0, 200]], (50, 1))]).astype(np.uint8)
    options = PreprocessOptions(units="m", remove_plane=False, remove_outliers=False, max_points=10,
                                min_points=2, require_volume=False)
    result = preprocess(np.vstack([red, blue]), colors_rgb=colors, options=options, rng=rng)
    order = np.argsort(result.points_m[:, 0])
    assert len(result.points_m) <= 10
    # Every output point is the centroid of some points of one cluster, colored by their mean.
    reds = result.colors_rgb[result.points_m[:, 0] < 0.05]
    assert np.all(reds[:, 2] == 0) and np.all((reds[:, 0] >= 240) & (reds[:, 0] <= 250))
    assert np.all(result.colors_rgb[result.points_m[:, 0] > 0.05] == [0, 0, 200])
    assert result.points_m[order[0], 0] < 0.05 < result.points_m[order[-1], 0]


def test_steps_are_reported_in_order_with_consistent_counts():
    scene = object_on_table(np.random.default_rng(9), density_per_m2=150_000.0)
    points = scene.points_m.copy()
    points[:17] = np.nan
    result = preprocess(points, options=PreprocessOptions(max_points=1000), rng=np.random.default_rng(0))
    assert [s.name for s in result.steps] == STEP_NAMES
    assert result.steps[0].points_in == len(points)
    assert result.steps[0].detail == "dropped 17 non-finite points"
    for before, after in zip(result.steps, result.steps[1:]):
        assert before.points_out == after.points_in
    assert result.steps[-1].points_out == len(result.points_m) <= 1000
    assert result.steps[-1].detail.startswith("voxel ") and result.steps[-1].detail.endswith(" mm")
    with pytest.raises(ValueError, match="read-only"):
        result.points_m[0, 0] = 0.0


def test_presampling_thins_large_clouds_before_the_plane_step():
    scene = object_on_table(np.random.default_rng(9), density_per_m2=150_000.0)
    n = len(scene.points_m)
    options = PreprocessOptions(max_points=1000, presample_points=n // 4)
    result = preprocess(scene.points_m, options=options, rng=np.random.default_rng(0))
    names = [s.name for s in result.steps]
    assert names == ["finite", "units", "presample", "support_plane", "outliers", "voxel"]
    presample = result.steps[2]
    assert presample.points_in == n and presample.points_out <= n // 4
    assert result.steps[3].points_in == presample.points_out
    assert result.support_plane is not None and len(result.points_m) <= 1000
    plain = preprocess(scene.points_m, options=PreprocessOptions(max_points=1000), rng=np.random.default_rng(0))
    assert np.degrees(np.arccos(abs(result.support_plane.normal @ plain.support_plane.normal))) < 2.0
    small = preprocess(scene.points_m, options=PreprocessOptions(presample_points=10 * n), rng=np.random.default_rng(0))
    assert "presample" not in [s.name for s in small.steps]  # within the presample budget: no step


def test_hundred_thousand_points_keep_the_budget():
    scene = object_on_table(np.random.default_rng(0), density_per_m2=265_000.0)
    assert len(scene.points_m) >= 100_000
    result = preprocess(scene.points_m, rng=np.random.default_rng(0))
    assert result.support_plane is not None
    assert len(result.points_m) <= PreprocessOptions().max_points


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("points", "error", "pattern"),
    [
        ([], DegenerateCloudError, "expected at least 10 points, got 0"),
        (np.empty((0, 3)), DegenerateCloudError, "expected at least 10 points, got 0"),
        ([[0.1, 0.2, 0.3]], DegenerateCloudError, "expected at least 10 points, got 1"),
        (np.full((20, 3), np.nan), DegenerateCloudError, "expected finite points, got none among 20"),
        (np.zeros((5, 2)), InputError, r"expected points as an \(n, 3\) array, got shape \(5, 2\)"),
        (np.zeros((4, 3, 1)), InputError, r"got shape \(4, 3, 1\)"),
        ([["a", "b", "c"]] * 12, InputError, "expected numeric points, got dtype <U1"),
        ([[1, 2, 3], [1, 2]], InputError, r"expected points as an \(n, 3\) array"),
        (np.ones((12, 3), dtype=bool), InputError, "expected numeric points, got dtype bool"),
        (np.zeros((30, 3)), DegenerateCloudError, "points coincide"),
    ],
)
def test_bad_points(points, error, pattern):
    with pytest.raises(error, match=pattern):
        preprocess(points, rng=np.random.default_rng(0))


def test_too_few_points_after_a_step():
    rng = np.random.default_rng(0)
    table = np.column_stack([rng.uniform(-0.3, 0.3, (5000, 2)), np.full(5000, 0.8)])
    above = np.array([[0.0, 0.0, 0.75], [0.01, 0.0, 0.74], [0.0, 0.01, 0.76]])
    pattern = "after support-plane removal: expected at least 10 points, got 3"
    with pytest.raises(DegenerateCloudError, match=pattern):
        preprocess(np.vstack([table, above]), rng=rng)


def test_flat_cloud_without_volume():
    rng = np.random.default_rng(0)
    sheet = np.column_stack([rng.uniform(-0.06, 0.06, (500, 2)), np.full(500, 0.7)])
    with pytest.raises(DegenerateCloudError, match="points are coplanar: smallest extent 0.0 mm across 0.1"):
        preprocess(sheet, rng=rng)
    result = preprocess(sheet, options=PreprocessOptions(require_volume=False), rng=rng)
    assert result.support_plane is None  # nothing stands on it


def test_bad_companions_and_options():
    points = _blob(np.random.default_rng(0), 100)
    rng = np.random.default_rng(0)
    expected = r"expected colors as an \(100, 3\) uint8 array, got shape "
    with pytest.raises(InputError, match=expected + r"\(100, 3\) int64"):
        preprocess(points, colors_rgb=np.zeros((100, 3), dtype=np.int64), rng=rng)
    with pytest.raises(InputError, match=expected + r"\(99, 3\)"):
        preprocess(points, colors_rgb=np.zeros((99, 3), dtype=np.uint8), rng=rng)
    with pytest.raises(InputError, match=r"expected viewpoint as a finite \(3,\) array"):
        preprocess(points, viewpoint=[0.0, np.nan, 0.0], rng=rng)
    with pytest.raises(InputError, match="expected rng as a numpy.random.Generator, got RandomState"):
        preprocess(points, rng=np.random.RandomState(0))  # type: ignore[arg-type]
    with pytest.raises(InputError, match="expected options as PreprocessOptions, got dict"):
        preprocess(points, options={"units": "m"}, rng=rng)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"units": "km"}, "expected units in"),
        ({"plane_distance_m": 0.0}, "expected plane_distance_m > 0, got 0.0"),
        ({"min_plane_fraction": 0.0}, r"expected min_plane_fraction in \(0.0, 1.0\], got 0.0"),
        ({"min_viewpoint_side_fraction": 1.0}, r"expected min_viewpoint_side_fraction in \[0.0, 1.0\)"),
        ({"min_view_angle_deg": 90.0}, r"expected min_view_angle_deg in \[0.0, 90.0\)"),
        ({"ransac_iterations": 0}, "expected ransac_iterations as an integer >= 1, got 0"),
        ({"ransac_confidence": 1.0}, r"expected ransac_confidence in \(0.0, 1.0\), got 1.0"),
        ({"ransac_confidence": 0.0}, r"expected ransac_confidence in \(0.0, 1.0\), got 0.0"),
        ({"outlier_neighbours": 2.5}, "expected outlier_neighbours as an integer >= 1, got 2.5"),
        ({"max_points": 5}, r"expected max_points as None or an integer >= min_points \(10\), got 5"),
        ({"presample_points": 3}, r"expected presample_points as None or an integer >= min_points \(10\), got 3"),
        ({"min_extent_m": 2.0, "max_extent_m": 1.0}, "expected 0 < min_extent_m < max_extent_m"),
        ({"extent_quantile": 0.5}, r"expected extent_quantile in \[0.0, 0.5\)"),
    ],
)
def test_bad_options(kwargs, pattern):
    with pytest.raises(InputError, match=pattern):
        PreprocessOptions(**kwargs)


# --------------------------------------------------------------------------- check_cloud


def test_check_cloud_messages():
    with pytest.raises(DegenerateCloudError, match="^expected at least 10 points, got 1$"):
        check_cloud([[0.0, 0.0, 0.0]], min_points=10)
    with pytest.raises(InputError, match=r"^expected points as an \(n, 3\) array, got shape \(5, 2\)$"):
        check_cloud(np.zeros((5, 2)), min_points=3)
    with pytest.raises(InputError, match="expected finite coordinates, got 1 of 4 points with NaN or inf"):
        check_cloud([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, np.inf]], min_points=3)
    with pytest.raises(DegenerateCloudError, match="points coincide: all 4 at one location"):
        check_cloud(np.ones((4, 3)), min_points=3)
    rectangle = np.array([[0, 0, 0], [0.12, 0, 0], [0, 0.05, 0], [0.12, 0.05, 0], [0.06, 0.02, 0]])
    coplanar = "^points are coplanar: smallest extent 0.0 mm across 0.12 m$"
    with pytest.raises(DegenerateCloudError, match=coplanar):
        check_cloud(rectangle, min_points=4)
    line = np.outer(np.linspace(0, 0.12, 6), [1.0, 0.0, 0.0])
    collinear = "^points are collinear: second extent 0.0 mm across 0.12 m$"
    with pytest.raises(DegenerateCloudError, match=collinear):
        check_cloud(line, min_points=4)


@settings(max_examples=50, deadline=None)
@given(
    quaternion=st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1),
    thickness_m=st.sampled_from([0.0, 1e-6, 0.01]),
    seed=st.integers(0, 2**16),
)
def test_check_cloud_detects_coplanarity_in_any_pose(quaternion, thickness_m, seed):
    rng = np.random.default_rng(seed)
    points = np.column_stack([rng.uniform(-0.1, 0.1, (200, 2)), rng.uniform(0, thickness_m, 200)])
    points = Rotation.from_quat(quaternion).apply(points) + rng.uniform(-1, 1, 3)
    if thickness_m < 1e-4:
        with pytest.raises(DegenerateCloudError, match="points are coplanar"):
            check_cloud(points, min_points=10)
    else:
        checked = check_cloud(points, min_points=10)
        assert checked.dtype == np.float64
        np.testing.assert_array_equal(checked, points)
