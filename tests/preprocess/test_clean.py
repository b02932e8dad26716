"""Stage 1 as a whole: the steps in order with their counts, presampling, and bad input refused."""

from __future__ import annotations

import numpy as np
import pytest
from tests.preprocess.scenes import object_on_table, random_blob

from affordgrasp.errors import DegenerateCloudError, InputError
from affordgrasp.preprocess import PreprocessOptions, preprocess

STEP_NAMES = ["finite", "units", "support_plane", "outliers", "voxel"]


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
    # A tiny object, six points of one surface 5 cm above the table: a support, but too few remain.
    above = np.column_stack([rng.uniform(0.001, 0.009, (6, 2)), np.full(6, 0.75)])
    pattern = "after support-plane removal: expected at least 10 points, got 6"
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
    points = random_blob(np.random.default_rng(0), 100)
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
