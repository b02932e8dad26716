"""Stage 1, the support plane: a table is told from a face of the object.

Single views ray-cast like a depth camera (tests/preprocess/views.py): the scene (the object and
the table around it in a crop) must give the table; the same view masked to the object must give
no plane, even where its largest plane is a face (a box's top, a cylinder's cap, a tray's floor),
and the step must say why. A fast subset of ``benchmarks/support_plane.py``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tests.preprocess.views import object_view

from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.pipeline.core import fit_cloud
from affordgrasp.preprocess import PreprocessOptions, preprocess
from affordgrasp.preprocess.plane import _grouped_quantile, support_evidence

ORIGIN = np.zeros(3)


def _errors(plane: SupportPlane, view) -> tuple[float, float]:
    """Degrees between the normals; metres between the planes at the object's centre."""
    angle = float(np.degrees(np.arccos(np.clip(plane.normal @ view.normal, -1.0, 1.0))))
    return angle, float(abs(plane.signed_distance(view.contact_m[None])[0]))


def _view(seed: int, shape: str, elevation_deg: float):
    rng = np.random.default_rng(seed)
    return object_view(rng, shape=shape, elevation_deg=elevation_deg, azimuth_rad=rng.uniform(0, 2 * np.pi),
                       distance_m=rng.uniform(0.6, 1.0), size_m=rng.uniform(0.08, 0.2))


@pytest.mark.parametrize(("shape", "elevation_deg"), [("box", 30.0), ("cylinder", 45.0), ("tray", 60.0),
                                                      ("sphere", 45.0)])
def test_table_found_in_the_scene_and_no_plane_on_the_object_alone(shape, elevation_deg):
    view = _view(7, shape, elevation_deg)
    scene = preprocess(view.points_m, rng=np.random.default_rng(0))
    assert scene.support_plane is not None, scene.steps[2].detail
    angle_deg, offset_m = _errors(scene.support_plane, view)
    assert angle_deg < 3.0 and offset_m < 0.005
    assert "seen past the object in 100% of the directions" in scene.steps[2].detail

    alone = preprocess(view.object_only(), rng=np.random.default_rng(0))
    assert alone.support_plane is None
    assert alone.steps[2].detail.startswith("no support plane: ")


@settings(max_examples=10, deadline=None)
@given(
    shape=st.sampled_from(["box", "cylinder", "tray"]),
    elevation_deg=st.floats(30.0, 60.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_a_flat_face_of_the_object_alone_is_not_a_support(shape, elevation_deg, seed):
    view = _view(seed, shape, elevation_deg)
    result = preprocess(view.object_only(), options=PreprocessOptions(max_points=None), rng=np.random.default_rng(seed))
    assert result.support_plane is None, result.steps[2].detail
    # Nothing of the object is cut away as "table".
    assert result.steps[2].points_out == result.steps[2].points_in


def test_a_tray_floor_is_ringed_by_its_walls():
    view = _view(3, "tray", 45.0)
    floor = SupportPlane(normal=view.normal, offset_m=view.offset_m - 0.004)  # the floor's top, 4 mm up
    evidence = support_evidence(view.object_only(), floor, ORIGIN, PreprocessOptions())
    assert evidence.surround_fraction < 0.55
    assert "directions around it" in evidence.reason
    table = SupportPlane(normal=view.normal, offset_m=view.offset_m)
    around = support_evidence(view.points_m, table, ORIGIN, PreprocessOptions())
    assert around.reason is None
    assert around.surround_fraction == 1.0 and around.below_fraction == 0.0


def test_a_surface_under_the_plane_refutes_it_but_scattered_returns_do_not():
    view = _view(5, "box", 45.0)
    table = SupportPlane(normal=view.normal, offset_m=view.offset_m)
    rng = np.random.default_rng(0)
    low, high = view.points_m.min(axis=0), view.points_m.max(axis=0)
    scattered = rng.uniform(low, high, size=(len(view.points_m) // 50, 3))  # 2 % stray returns
    scattered = scattered[table.signed_distance(scattered) < -0.01]
    with_strays = support_evidence(np.vstack([view.points_m, scattered]), table, ORIGIN, PreprocessOptions())
    assert len(scattered) > 50
    assert with_strays.below_fraction < PreprocessOptions().max_below_fraction and with_strays.reason is None
    # A patch of surface 3 cm under the table next to the object, as a face behind a face would be.
    u = np.cross(view.normal, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(view.normal, u)
    st = rng.uniform(-0.03, 0.03, size=(400, 2))
    patch = view.contact_m - 0.03 * view.normal + st[:, :1] * u + st[:, 1:] * v
    refuted = support_evidence(np.vstack([view.points_m, patch]), table, ORIGIN, PreprocessOptions())
    assert refuted.below_fraction > 0.01
    assert "under it" in refuted.reason


def test_nothing_standing_on_a_plane_is_no_support():
    rng = np.random.default_rng(1)
    sheet = np.column_stack([rng.uniform(-0.1, 0.1, (3000, 2)), np.full(3000, 0.8)])
    evidence = support_evidence(sheet, SupportPlane([0.0, 0.0, -1.0], 0.8), ORIGIN, PreprocessOptions())
    assert evidence.object_points == 0
    assert evidence.reason.startswith("nothing clearly stands on it")


def test_a_given_plane_or_no_plane_still_wins():
    view = _view(11, "box", 45.0)
    table = SupportPlane(normal=view.normal, offset_m=view.offset_m)
    given_plane = preprocess(view.object_only(), support_plane=table, rng=np.random.default_rng(0))
    assert given_plane.support_plane is table
    assert given_plane.steps[2].detail == "given plane"
    off = preprocess(view.points_m, options=PreprocessOptions(remove_plane=False), rng=np.random.default_rng(0))
    assert off.support_plane is None and off.steps[2].detail == "disabled"


def test_the_reason_reaches_the_fit_report():
    view = _view(2, "cylinder", 30.0)
    payload = fit_cloud(view.object_only(), viewpoint=ORIGIN, rng=np.random.default_rng(0)).to_dict()
    assert payload["support_plane"] is None
    step = next(s for s in payload["preprocessing"] if s["step"] == "support_plane")
    assert step["detail"].startswith("no support plane: ")
    assert step["points_in"] == step["points_out"]


@given(
    values=st.lists(st.floats(0.0, 10.0), min_size=1, max_size=60),
    seed=st.integers(0, 2**32 - 1),
    quantile=st.sampled_from([0.0, 0.5, 0.95, 1.0]),
)
def test_grouped_quantile_matches_numpy_per_group(values, seed, quantile):
    values = np.array(values)
    groups = np.random.default_rng(seed).integers(0, 5, size=len(values))
    expected = [np.quantile(values[groups == g], quantile, method="lower") if np.any(groups == g) else 0.0
                for g in range(6)]
    np.testing.assert_array_equal(_grouped_quantile(values, groups, 6, quantile), expected)
