"""Stage 1, the support plane under low objects and under an object's own floor.

A flat bar lying on a table (a knife's or a toothbrush's handle, about 1 cm high, so that most
of what rises past 7.5 mm stays under 10 mm) and a bin whose floor, 9 mm thick, holds more
points than the table around it, ray-cast like the views of ``tests/preprocess/views.py`` (Kinect focal
length and depth noise, a crop of the object's box plus 8 pixels). The scene must give the
table; the object alone, no plane.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tests.preprocess.views import View, _hit_rect, camera_pose, crop_rays

from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.preprocess import preprocess


def _rects(shape: str, length_m: float, width_m: float, height_m: float) -> list[tuple]:
    """The object's faces as rectangles (centre, axis 1, axis 2, half 1, half 2), object frame
    (z up, its centre on the table at the origin): a closed box for ``"bar"``; for ``"bin"``,
    four walls ``height_m`` high and a floor 9 mm thick."""
    x, y, z = np.eye(3)
    hx, hy, hz = length_m / 2, width_m / 2, height_m / 2
    walls = [([hx, 0, hz], y, z, hy, hz), ([-hx, 0, hz], y, z, hy, hz),
             ([0, hy, hz], x, z, hx, hz), ([0, -hy, hz], x, z, hx, hz)]
    top = 2 * hz if shape == "bar" else 0.009
    return [([0, 0, top], x, y, hx, hy), *walls]


def _view(rng: np.random.Generator, shape: str, size_m: tuple[float, float, float], elevation_deg: float,
          azimuth_rad: float, distance_m: float) -> View:
    """One view of the object on a large table, ray-cast as a depth camera at the origin sees it."""
    camera, cam_axes = camera_pose(elevation_deg, azimuth_rad, distance_m)
    length, width, height = size_m
    corners = np.array([[sx * length / 2, sy * width / 2, h] for sx in (-1, 1) for sy in (-1, 1) for h in (0, height)])
    rays_cam, rays = crop_rays(corners, camera, cam_axes, 8)
    with np.errstate(divide="ignore", invalid="ignore"):  # rays parallel to a face never meet it
        t_object = np.min([_hit_rect(camera, rays, np.array(c, float), a1, a2, h1, h2)
                           for c, a1, a2, h1, h2 in _rects(shape, *size_m)], axis=0)
        t_table = np.where(rays[:, 2] < 0, -camera[2] / rays[:, 2], np.inf)
    depth = np.minimum(t_object, t_table)
    seen = np.isfinite(depth)
    depth, on_object = depth[seen], (t_object <= t_table)[seen]
    depth = depth + rng.normal(size=len(depth)) * (0.0012 + 0.0019 * (depth - 0.4) ** 2)
    normal = cam_axes @ np.array([0.0, 0.0, 1.0])
    contact = -cam_axes @ camera
    return View(rays_cam[seen] * depth[:, None], on_object, normal, float(-normal @ contact), contact)


def _check(view: View, seed: int) -> None:
    scene = preprocess(view.points_m, rng=np.random.default_rng(seed))
    plane: SupportPlane | None = scene.support_plane
    assert plane is not None, scene.steps[2].detail
    angle_deg = np.degrees(np.arccos(np.clip(plane.normal @ view.normal, -1.0, 1.0)))
    assert angle_deg < 3.0 and abs(plane.signed_distance(view.contact_m[None])[0]) < 0.005, scene.steps[2].detail
    alone = preprocess(view.object_only(), rng=np.random.default_rng(seed))
    assert alone.support_plane is None, alone.steps[2].detail


@settings(max_examples=8, deadline=None)
@given(
    height_m=st.floats(0.009, 0.010),
    elevation_deg=st.floats(30.0, 60.0),
    azimuth_rad=st.floats(0.0, 2 * np.pi),
    seed=st.integers(0, 2**32 - 1),
)
def test_a_low_bar_on_a_table_keeps_its_table(height_m, elevation_deg, azimuth_rad, seed):
    rng = np.random.default_rng(seed)
    view = _view(rng, "bar", (0.15, 0.025, height_m), elevation_deg, azimuth_rad, rng.uniform(0.6, 0.8))
    heights = SupportPlane(view.normal, view.offset_m).signed_distance(view.object_only())
    rising = heights > 0.0075
    assert np.mean(heights[rising] > 0.01) < 0.6  # the case: most of what rises past 7.5 mm stays under 10 mm
    _check(view, seed)


@pytest.mark.parametrize(("elevation_deg", "seed"), [(45.0, 1), (45.0, 2), (60.0, 1), (60.0, 2)])
def test_a_bin_floor_larger_than_the_table_in_view_is_not_the_end_of_the_search(elevation_deg, seed):
    rng = np.random.default_rng(seed)
    view = _view(rng, "bin", (0.3, 0.25, 0.05), elevation_deg, rng.uniform(0, 2 * np.pi), 0.7)
    floor = SupportPlane(view.normal, view.offset_m - 0.009).signed_distance(view.points_m)
    table = SupportPlane(view.normal, view.offset_m).signed_distance(view.points_m)
    assert np.sum(np.abs(floor) < 0.005) > np.sum(np.abs(table) < 0.005)  # the floor is the largest plane
    _check(view, seed)
