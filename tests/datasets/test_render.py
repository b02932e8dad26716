"""The simulated RGB-D camera: framing, the OpenGL projection, depth noise, and PyBullet."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from affordgrasp.datasets._assets import catalogue, placement_pose
from affordgrasp.datasets._render import (
    KINECT_V1,
    DepthNoiseModel,
    TabletopScene,
    projection_matrix_gl,
    viewing_distance_m,
)
from affordgrasp.errors import InputError
from affordgrasp.geometry.camera import (
    CameraIntrinsics,
    backproject,
    look_at_cam2table,
    project_points,
    transform_points,
)

from tests.geometry.strategies import finite, intrinsics_strategy



def test_depth_noise_rejects_a_negative_scale() -> None:
    with pytest.raises(InputError, match="depth-noise scale"):
        DepthNoiseModel(scale=-1.0)


def test_viewing_distance_keeps_the_object_in_the_field_of_view() -> None:
    assert viewing_distance_m(0.01, KINECT_V1) == pytest.approx(0.7)  # never closer than the minimum
    radius = 0.25
    distance = viewing_distance_m(radius, KINECT_V1)
    assert math.asin(radius / distance) < KINECT_V1.vertical_fov_rad / 2


@given(intrinsics_strategy, st.floats(-0.4, 0.4, **finite), st.floats(-0.3, 0.3, **finite))
def test_projection_matrix_maps_opencv_pixels_to_tinyrenderer_samples(intrinsics: CameraIntrinsics,
                                                                      x: float, y: float) -> None:
    # TinyRenderer samples pixel (u, v) at NDC (2u/w - 1, 2(h - 1 - v)/h - 1); a point whose
    # OpenCV projection is (u, v) must land exactly there.
    point_cam = np.array([x, y, 1.0])
    u, v = project_points(point_cam[None], intrinsics)[0]
    proj = np.asarray(projection_matrix_gl(intrinsics, 0.05, 6.0)).reshape(4, 4).T
    clip = proj @ np.array([x, -y, -1.0, 1.0])  # OpenGL camera axes
    ndc = clip[:2] / clip[3]
    w, h = intrinsics.width, intrinsics.height
    np.testing.assert_allclose(ndc, [2 * u / w - 1, 2 * (h - 1 - v) / h - 1], atol=1e-9)


@given(st.floats(0.4, 4.4, **finite), st.floats(0.01, 0.5, **finite), st.floats(0, 1.2, **finite))
def test_axial_sigma_grows_with_depth_and_angle(z: float, dz: float, angle: float) -> None:
    model = DepthNoiseModel()
    z2 = min(z + dz, 4.5)
    assert model.axial_sigma_m(np.array(z2), np.array(0.0)) >= model.axial_sigma_m(np.array(z), np.array(0.0))
    assert model.axial_sigma_m(np.array(z), np.array(angle + 0.05)) >= model.axial_sigma_m(np.array(z), np.array(angle))
    assert model.axial_sigma_m(np.array(z), np.array(0.0)) >= model.sigma_const_m


def test_noise_matches_the_published_model_at_one_metre() -> None:
    model = DepthNoiseModel()
    depth = np.full((300, 300), 1.0)
    measured = model.apply(depth, np.zeros_like(depth), rng=np.random.default_rng(0))
    error = measured.astype(np.float64) - depth
    sigma = 0.0012 + 0.0019 * 0.6**2  # Nguyen et al. at z = 1 m, theta = 0
    step = 1.0**2 * 0.125 / (580 * 0.075)  # Khoshelham & Oude Elberink disparity step at 1 m
    expected = math.sqrt(sigma**2 + step**2 / 12)
    assert abs(error.mean()) < 2e-4
    assert error.std() == pytest.approx(expected, rel=0.1)
    # Readings sit on the disparity lattice: f b / z is a multiple of 1/8 pixel.
    disparity_steps = 580 * 0.075 / measured / 0.125
    np.testing.assert_allclose(disparity_steps, np.round(disparity_steps), atol=1e-3)


def test_noise_off_is_exact_and_out_of_range_reads_zero() -> None:
    depth = np.array([[0.0, 0.3, 0.8, 1.234567, 5.0]])
    measured = DepthNoiseModel(scale=0.0).apply(depth, np.zeros_like(depth), rng=np.random.default_rng(0))
    np.testing.assert_array_equal(measured, np.array([[0.0, 0.0, 0.8, 1.234567, 0.0]], dtype=np.float32))
    noisy = DepthNoiseModel().apply(depth, np.zeros_like(depth), rng=np.random.default_rng(0))
    assert noisy[0, 0] == 0 and noisy[0, 1] == 0 and noisy[0, 4] == 0


def test_noise_is_a_function_of_the_generator() -> None:
    model = DepthNoiseModel()
    depth = np.full((20, 20), 1.5)
    first = model.apply(depth, np.zeros_like(depth), rng=np.random.default_rng(7))
    again = model.apply(depth, np.zeros_like(depth), rng=np.random.default_rng(7))
    other = model.apply(depth, np.zeros_like(depth), rng=np.random.default_rng(8))
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)


def test_grazing_surfaces_are_noisier() -> None:
    model = DepthNoiseModel()
    k = KINECT_V1.scaled(0.5)
    # A plane facing the camera, then the same plane steeply tilted about the x axis.
    flat = np.full((k.height, k.width), 1.0)
    rows = (np.arange(k.height) - k.cy) / k.fy
    tilted = np.repeat((1.0 / (1.0 + 2.0 * rows))[:, None], k.width, axis=1)  # plane z = 1 - 2y
    rng = np.random.default_rng(0)
    err_flat = model.measure(flat, k, rng=rng) - flat
    middle = slice(k.height // 2 - 10, k.height // 2 + 10)
    err_tilt = model.measure(tilted, k, rng=rng)[middle] - tilted[middle]
    assert err_tilt.std() > 1.2 * err_flat.std()


@pytest.fixture(scope="module")
def scene() -> TabletopScene:
    with TabletopScene() as tabletop:
        yield tabletop


@pytest.mark.parametrize("intrinsics", [KINECT_V1, KINECT_V1.scaled(0.5),
                                        replace(KINECT_V1.scaled(0.5), cx=141.3, cy=131.8)],
                         ids=["640x480", "320x240", "off-centre"])
def test_rendered_table_lies_on_the_table_plane(scene: TabletopScene, intrinsics: CameraIntrinsics) -> None:
    # The table top is z = 0 exactly: a wrong pixel convention shows up as a tilt of the plane.
    asset = next(a for a in catalogue() if a.name == "soda_can")
    placed = scene.place(asset, textured=False)
    try:
        cam2table = look_at_cam2table(placed.centre_table, 0.8, math.radians(40), 0.3)
        image = scene.render(placed, cam2table, intrinsics)
    finally:
        scene.remove(placed)
    table = (~image.object_mask) & (image.depth_m > 0) & (image.depth_m < 3.0)
    assert table.sum() > 0.3 * table.size
    points = transform_points(cam2table, backproject(image.depth_m, table, intrinsics))
    assert np.percentile(np.abs(points[:, 2]), 99) < 2e-5
    assert image.object_mask.sum() > 100
    assert image.rgb.shape == (intrinsics.height, intrinsics.width, 3) and image.rgb.dtype == np.uint8


def test_placed_pose_is_the_computed_placement(scene: TabletopScene) -> None:
    for name in ("milk_carton", "rubber_duck", "wine_bottle"):
        asset = next(a for a in catalogue() if a.name == name)
        placed = scene.place(asset, textured=False)
        scene.remove(placed)
        np.testing.assert_allclose(placed.obj2table, placement_pose(asset).obj2table, atol=1e-9)
        assert len(placed.body_ids) == len(asset.mesh_files)


def test_an_stl_mesh_renders_in_its_plain_color(scene: TabletopScene) -> None:
    # STL carries no materials: the row's rgba colors it (a blue toothbrush lying on the table).
    asset = next(a for a in catalogue() if a.name == "toothbrush")
    assert asset.mesh_files[0].endswith(".stl")
    placed = scene.place(asset)
    try:
        cam2table = look_at_cam2table(placed.centre_table, 0.7, math.radians(45), 0.5)
        image = scene.render(placed, cam2table, KINECT_V1.scaled(0.5))
    finally:
        scene.remove(placed)
    assert image.object_mask.sum() > 50
    mean = image.rgb[image.object_mask].astype(float).mean(axis=0)
    assert mean[2] > mean[0] + 40 and mean[2] > mean[1]
    points = transform_points(cam2table, backproject(image.depth_m, image.object_mask, KINECT_V1.scaled(0.5)))
    assert points[:, 2].min() > -1e-3 and points[:, 2].max() < placed.height_m + 1e-3
