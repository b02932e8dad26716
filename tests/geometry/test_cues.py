"""Geometric cues: an open cavity, flatness, elongation and extents, from an object's cloud.

The objects are sampled surfaces standing on a table (table frame: z up, the top at z = 0)
and seen by a depth camera through a z-buffer, so that a view holds only what the camera sees.
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from affordgrasp.errors import DegenerateCloudError, InputError
from affordgrasp.geometry.cues import CloudCues, CueOptions, cloud_cues
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.geometry.superquadric import Superquadric

TABLE = SupportPlane(normal=np.array([0.0, 0.0, 1.0]), offset_m=0.0)
SPACING_M = 0.001


def _disc(radius_m: float, z_m: float, inner_m: float = 0.0) -> np.ndarray:
    """Points of an annulus (a disc for inner 0) at height z, about SPACING_M apart."""
    g = np.arange(-radius_m, radius_m + SPACING_M, SPACING_M)
    x, y = (a.ravel() for a in np.meshgrid(g, g))
    r = np.hypot(x, y)
    keep = (r <= radius_m) & (r >= inner_m)
    return np.column_stack([x[keep], y[keep], np.full(keep.sum(), z_m)])


def _tube(radius_m: float, z0_m: float, z1_m: float) -> np.ndarray:
    """Points of a vertical cylinder wall."""
    angles = np.arange(0.0, 2 * np.pi, SPACING_M / radius_m)
    z = np.arange(z0_m, z1_m + SPACING_M / 2, SPACING_M)
    a, zz = (v.ravel() for v in np.meshgrid(angles, z))
    return np.column_stack([radius_m * np.cos(a), radius_m * np.sin(a), zz])


def _rect(origin, u, v) -> np.ndarray:
    """Points of the parallelogram origin + s u + t v, s and t in [0, 1]."""
    u, v = np.asarray(u, float), np.asarray(v, float)
    s = np.linspace(0, 1, max(2, int(np.linalg.norm(u) / SPACING_M) + 1))
    t = np.linspace(0, 1, max(2, int(np.linalg.norm(v) / SPACING_M) + 1))
    ss, tt = (a.ravel()[:, None] for a in np.meshgrid(s, t))
    return np.asarray(origin, float) + ss * u + tt * v


def open_cup(radius_m=0.04, height_m=0.09, wall_m=0.004, bottom_m=0.006) -> np.ndarray:
    """A hollow cylinder with a bottom: a cup, bowl or pot without a handle."""
    inner = radius_m - wall_m
    return np.concatenate([_tube(radius_m, 0.0, height_m), _tube(inner, bottom_m, height_m),
                           _disc(inner, bottom_m), _disc(radius_m, height_m, inner), _disc(radius_m, 0.0)])


def closed_can(radius_m=0.033, height_m=0.12) -> np.ndarray:
    return np.concatenate([_tube(radius_m, 0.0, height_m), _disc(radius_m, height_m), _disc(radius_m, 0.0)])


def box(size_m) -> np.ndarray:
    """A closed box on the table, centred on the z axis."""
    lx, ly, lz = size_m
    o = np.array([-lx / 2, -ly / 2, 0.0])
    x, y, z = np.array([lx, 0, 0]), np.array([0, ly, 0]), np.array([0, 0, lz])
    return np.concatenate([_rect(o, x, y), _rect(o + z, x, y), _rect(o, x, z), _rect(o + y, x, z),
                           _rect(o, y, z), _rect(o + x, y, z)])


SURFACES = {"cup": open_cup, "can": closed_can, "flat_box": lambda: box((0.20, 0.15, 0.02)),
            "long_box": lambda: box((0.25, 0.03, 0.03)), "box": lambda: box((0.08, 0.06, 0.12))}


def camera(elevation_deg: float, azimuth_deg: float = 20.0, distance_m: float = 0.6) -> np.ndarray:
    """(3,) camera centre, table frame, looking at a point 4 cm above the origin."""
    e, a = np.deg2rad(elevation_deg), np.deg2rad(azimuth_deg)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)]) * distance_m + [0, 0, 0.04]


def seen_from(points_m: np.ndarray, camera_m: np.ndarray, *, pixel_rad: float = 0.003,
              noise_m: float = 0.001, seed: int = 0) -> np.ndarray:
    """The points a camera at ``camera_m`` sees: the nearest per pixel (pixels of ``pixel_rad``
    seen from the camera, 1.8 mm at 0.6 m, coarser than the samples so no surface shows through
    another), with Gaussian noise along the line of sight."""
    forward = np.array([0.0, 0.0, 0.04]) - camera_m
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rel = points_m - camera_m
    depth = rel @ forward
    pixel = np.floor(np.column_stack([rel @ right, rel @ down]) / depth[:, None] / pixel_rad).astype(np.int64)
    order = np.lexsort((depth, pixel[:, 1], pixel[:, 0]))
    first = np.ones(len(order), dtype=bool)
    first[1:] = np.any(np.diff(pixel[order], axis=0) != 0, axis=1)
    seen = points_m[order[first]]
    ray = seen - camera_m
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    return seen + np.random.default_rng(seed).normal(0.0, noise_m, (len(seen), 1)) * ray


@functools.lru_cache(maxsize=None)
def view(name: str, elevation_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """A single view of one of SURFACES from the given elevation: (points, camera centre)."""
    centre = camera(elevation_deg)
    return seen_from(SURFACES[name](), centre), centre


def model_of(points_m: np.ndarray) -> Superquadric:
    """A stand-in fitted model: the points' box, upright."""
    low, high = points_m.min(axis=0), points_m.max(axis=0)
    return Superquadric(scale=np.maximum((high - low) / 2, 1e-3), exponents=np.array([0.1, 1.0]),
                        translation=(high + low) / 2)


def measure(points_m, viewpoint_m, **kwargs) -> CloudCues:
    return cloud_cues(points_m, model_of(points_m), support_plane=TABLE, viewpoint_m=viewpoint_m, **kwargs)


# -- the cavity ------------------------------------------------------------------------------
@pytest.mark.parametrize("elevation_deg", [30.0, 45.0, 60.0])
def test_an_open_cup_has_an_open_cavity_and_closed_objects_do_not(elevation_deg):
    cup = measure(*view("cup", elevation_deg))
    assert cup.cavity > 0.08  # inside the cup, from every elevation (a tenth of the view at 30 degrees)
    assert 0.015 <= cup.cavity_depth_m <= 0.09
    assert cup.view_elevation_rad == pytest.approx(np.deg2rad(elevation_deg), abs=np.deg2rad(8))
    for closed in ("can", "box", "flat_box", "long_box"):
        assert measure(*view(closed, elevation_deg)).cavity < 0.01, closed


def test_the_outside_of_a_bowl_widening_upwards_is_not_a_cavity():
    # A closed cone frustum, wider at the top: its outer wall lies under its top's outline.
    z = np.arange(0.0, 0.06, SPACING_M)
    walls = [_disc(0.03 + 0.5 * h, h) for h in z]  # stacked discs, each kept only at its edge
    ring = np.concatenate([w[np.hypot(w[:, 0], w[:, 1]) >= 0.03 + 0.5 * h - 1.5 * SPACING_M]
                           for w, h in zip(walls, z)])
    solid = np.concatenate([ring, _disc(0.03 + 0.5 * 0.06, 0.06)])
    for elevation in (30.0, 45.0):
        points, centre = seen_from(solid, camera(elevation)), camera(elevation)
        assert measure(points, centre).cavity < 0.01


def test_a_side_view_cannot_tell_and_says_unknown():
    points, centre = view("cup", 3.0)
    cues = measure(points, centre)
    assert cues.cavity is None and cues.cavity_depth_m is None
    assert cues.view_elevation_rad < np.deg2rad(5)
    assert cues.height_m == pytest.approx(0.09, abs=0.005)  # the other measures stand


def test_a_complete_cloud_is_seen_from_straight_above():
    cup = cloud_cues(open_cup(), model_of(open_cup()), support_plane=TABLE)
    assert cup.cavity > 0.3 and cup.view_elevation_rad is None
    for closed in ("can", "box"):
        surface = SURFACES[closed]()
        assert cloud_cues(surface, model_of(surface), support_plane=TABLE).cavity < 0.01


def test_without_a_plane_an_up_hint_or_the_camera_signs_the_vertical():
    points, centre = view("cup", 45.0)
    with_plane = measure(points, centre)
    hinted = cloud_cues(points, model_of(points), viewpoint_m=centre, up=[0, 0, 1])
    assert hinted.cavity == pytest.approx(with_plane.cavity, abs=0.02)
    # The stand-in model is upright, so its z axis signed towards the camera is the vertical.
    from_camera = cloud_cues(points, model_of(points), viewpoint_m=centre)
    assert np.allclose(from_camera.vertical, [0, 0, 1]) and from_camera.cavity == pytest.approx(hinted.cavity)
    unsigned = cloud_cues(points, model_of(points))  # no plane, no hint, no camera: which way is up?
    assert unsigned.cavity is None and unsigned.height_m == pytest.approx(with_plane.height_m, abs=0.005)


def test_an_object_too_low_to_hold_anything_has_no_cavity():
    points, centre = view("flat_box", 45.0)
    thin = points[points[:, 2] <= 0.012]
    assert measure(thin, centre).cavity == 0.0


# -- proportions and extents ------------------------------------------------------------------
def test_a_flat_box_is_flat_and_a_long_box_elongated():
    flat = measure(*view("flat_box", 45.0))
    assert flat.flatness < 0.15 and flat.elongation < 1.5
    assert flat.height_m == pytest.approx(0.02, abs=0.004)
    assert flat.length_m == pytest.approx(0.20, abs=0.01) and flat.width_m == pytest.approx(0.15, abs=0.01)
    long = measure(*view("long_box", 45.0))
    assert long.elongation > 6.0 and long.extent_m == pytest.approx(0.25, abs=0.01)
    upright = measure(*view("box", 45.0))
    assert upright.flatness > 0.4 and upright.elongation < 2.0
    assert upright.extents_m == pytest.approx((0.12, 0.08, 0.06), abs=0.006)


# -- invariance --------------------------------------------------------------------------------
def _moved(points, centre, rotation, shift):
    """Points, camera, table and model moved rigidly: p -> R p + t."""
    plane = SupportPlane(normal=rotation @ TABLE.normal, offset_m=TABLE.offset_m - (rotation @ TABLE.normal) @ shift)
    sq = model_of(points)
    model = Superquadric(scale=sq.scale, exponents=sq.exponents, rotation=rotation @ sq.rotation,
                         translation=rotation @ sq.translation + shift)
    return points @ rotation.T + shift, centre @ rotation.T + shift, plane, model


def _same(a: CloudCues, b: CloudCues, n_points: int) -> None:
    for name in ("height_m", "length_m", "width_m", "view_elevation_rad"):
        assert getattr(a, name) == pytest.approx(getattr(b, name), abs=1e-6), name
    assert a.flatness == pytest.approx(b.flatness, abs=1e-6) and a.elongation == pytest.approx(b.elongation, rel=1e-6)
    assert (a.cavity is None) == (b.cavity is None)
    if a.cavity is not None:
        assert a.cavity == pytest.approx(b.cavity, abs=3.0 / n_points)  # a point on a boundary may flip


@settings(max_examples=25, deadline=None)
@given(st.sampled_from(sorted(SURFACES)), st.sampled_from([30.0, 45.0, 60.0]), st.floats(-np.pi, np.pi),
       st.tuples(*[st.floats(-2.0, 2.0)] * 3))
def test_cues_do_not_change_with_a_turn_about_the_vertical_or_a_move(name, elevation, angle, shift):
    points, centre = view(name, elevation)
    before = measure(points, centre)
    moved, camera_m, plane, model = _moved(points, centre, Rotation.from_rotvec([0, 0, angle]).as_matrix(),
                                           np.array(shift))
    after = cloud_cues(moved, model, support_plane=plane, viewpoint_m=camera_m)
    _same(before, after, len(points))
    assert np.allclose(after.vertical, [0, 0, 1])


@settings(max_examples=15, deadline=None)
@given(st.sampled_from(["cup", "can", "flat_box"]), st.integers(0, 2**31 - 1))
def test_cues_do_not_change_with_the_cloud_frame(name, seed):
    points, centre = view(name, 45.0)
    rotation = Rotation.random(random_state=seed).as_matrix()  # a camera frame, say
    moved, camera_m, plane, model = _moved(points, centre, rotation, np.array([0.1, -0.2, 0.7]))
    after = cloud_cues(moved, model, support_plane=plane, viewpoint_m=camera_m)
    _same(measure(points, centre), after, len(points))
    assert np.allclose(after.vertical, rotation[:, 2])


# -- the value object and its checks --------------------------------------------------------------
def test_cues_are_a_frozen_value_with_a_json_form():
    cues = measure(*view("cup", 45.0))
    payload = json.loads(json.dumps(cues.to_dict()))
    assert payload["extent_m"] == pytest.approx(cues.extent_m) and payload["cavity"] == pytest.approx(cues.cavity)
    assert set(payload) >= {"height_m", "length_m", "width_m", "flatness", "elongation", "cavity", "vertical"}
    with pytest.raises(AttributeError):
        cues.cavity = 0.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        cues.vertical[0] = 1.0
    unknown = measure(*view("cup", 3.0)).to_dict()
    assert unknown["cavity"] is None and unknown["cavity_depth_m"] is None


def test_bad_input_is_refused():
    points, centre = view("can", 45.0)
    with pytest.raises(DegenerateCloudError):
        measure(points[:5], centre)
    with pytest.raises(InputError):
        measure(np.full((100, 3), np.nan), centre)
    with pytest.raises(InputError, match="viewpoint_m"):
        measure(points, [0.0, 1.0])
    with pytest.raises(InputError, match="Superquadric"):
        cloud_cues(points, "a can", support_plane=TABLE)
    for bad in ({"rim_depth_m": 0.0}, {"band_m": -1.0}, {"max_levels": 2}, {"trim_fraction": 0.5},
                {"max_rim_gap_rad": 4.0}, {"outline_margin_m": True}):
        with pytest.raises(InputError):
            CueOptions(**bad)
