"""Stage 1, the support plane: found under objects, not taken from an object's own face, the RANSAC stopping bound."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tests.preprocess.scenes import OBJECT, TABLE, kept_mask, object_on_table, random_blob

from affordgrasp.errors import DegenerateCloudError, InputError
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.preprocess import PreprocessOptions, preprocess
from affordgrasp.preprocess.plane import ransac_draws

KEEP_ALL = PreprocessOptions(max_points=None)


@settings(max_examples=25, deadline=None)
@given(
    shape=st.sampled_from(["box", "sphere"]),
    # Views from 15 to 60 degrees above the table; from steeper, too little of the table may show
    # past the object for it to count as a support (the pre-processing report says so). These
    # scenes draw the table through the object (no occlusion), so an object large and close
    # enough to hide most of the table behind it is left to the ray-cast views of
    # tests/preprocess/test_support_evidence.py.
    tilt_deg=st.floats(15.0, 60.0),
    roll_rad=st.floats(0.0, 2 * np.pi),
    distance_m=st.floats(0.6, 1.2),
    size_m=st.floats(0.08, 0.15),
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
    kept = kept_mask(scene.points_m, result.points_m)
    # A small box seen at a grazing angle loses a few more of its base points to the plane's band.
    assert kept[scene.label == OBJECT].mean() >= 0.94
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
    kept = kept_mask(scene.points_m, result.points_m)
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
    result = preprocess(random_blob(np.random.default_rng(0), 2000), options=KEEP_ALL, rng=np.random.default_rng(0))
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
    assert ransac_draws(0.5, 0.999) == pytest.approx(51.73, abs=0.01)
    assert ransac_draws(0.2, 0.999) > ransac_draws(0.5, 0.999) > ransac_draws(0.5, 0.99)
    assert ransac_draws(1.0, 0.999) == 1.0
    assert ransac_draws(0.0, 0.999) == np.inf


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
    blob = random_blob(rng, 3000)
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
