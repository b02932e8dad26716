"""Stage 1, outliers and voxels: strays removed, the point budget kept, centroids and colors averaged."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from tests.preprocess.scenes import kept_mask, random_blob

from affordgrasp.preprocess import PreprocessOptions, preprocess

KEEP_ALL = PreprocessOptions(max_points=None)


def test_isolated_points_are_removed_as_outliers():
    rng = np.random.default_rng(1)
    blob = random_blob(rng, 2000)
    strays = np.array([[0.5, 0.5, 0.2], [-0.4, 0.3, 1.1], [0.3, -0.5, 0.9]])
    result = preprocess(np.vstack([blob, strays]), options=KEEP_ALL, rng=rng)
    kept = kept_mask(np.vstack([blob, strays]), result.points_m)
    assert not kept[-3:].any()
    assert kept[:-3].mean() > 0.95


@settings(max_examples=30, deadline=None)
@given(n=st.integers(200, 6000), budget=st.integers(50, 3000), flat=st.booleans(), seed=st.integers(0, 2**16))
def test_voxel_budget_respected_and_deterministic(n, budget, flat, seed):
    rng = np.random.default_rng(seed)
    points = random_blob(rng, n)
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
