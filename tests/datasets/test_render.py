"""The simulated RGB-D camera: intrinsics, poses, back-projection, depth noise, and PyBullet."""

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
    CameraIntrinsics,
    DepthNoiseModel,
    TabletopScene,
    backproject,
    look_at_cam2table,
    transform_points,
    viewing_distance_m,
)
from affordgrasp.errors import InputError

finite = dict(allow_nan=False, allow_infinity=False)
intrinsics_strategy = st.builds(
    CameraIntrinsics,
    width=st.integers(16, 800), height=st.integers(16, 600),
    fx=st.floats(100, 1500, **finite), fy=st.floats(100, 1500, **finite),
    cx=st.floats(-5, 700, **finite), cy=st.floats(-5, 500, **finite),
)


def _project(intrinsics: CameraIntrinsics, points_cam: np.ndarray) -> np.ndarray:
    """OpenCV projection of (n, 3) camera-frame points to (n, 2) pixel coordinates."""
    uv = points_cam[:, :2] / points_cam[:, 2:3]
    return uv * [intrinsics.fx, intrinsics.fy] + [intrinsics.cx, intrinsics.cy]


@given(intrinsics_strategy, st.data())
def test_backproject_inverts_projection_at_pixel_centres(intrinsics: CameraIntrinsics, data: st.DataObject) -> None:
    u = data.draw(st.integers(0, intrinsics.width - 1))
    v = data.draw(st.integers(0, intrinsics.height - 1))
    depth_m = data.draw(st.floats(0.3, 5.0, **finite))
    depth = np.zeros((intrinsics.height, intrinsics.width))
    depth[v, u] = depth_m
    points = backproject(depth, depth > 0, intrinsics)
    assert points.shape == (1, 3)
    assert points[0, 2] == pytest.approx(depth_m)
    np.testing.assert_allclose(_project(intrinsics, points)[0], [u, v], atol=1e-7)


def test_backproject_keeps_only_masked_pixels_with_readings() -> None:
    k = KINECT_V1.scaled(0.1)
    depth = np.full((k.height, k.width), 1.0)
    depth[0, :] = 0.0
    mask = np.zeros_like(depth, dtype=bool)
    mask[:2, :3] = True
    assert backproject(depth, mask, k).shape == (3, 3)
    with pytest.raises(InputError, match="expected depth and mask of shape"):
        backproject(depth[:-1], mask[:-1], k)


@given(intrinsics_strategy, st.floats(0.2, 3.0, **finite), st.data())
def test_scaled_and_cropped_intrinsics_keep_pixel_centres(intrinsics: CameraIntrinsics, factor: float,
                                                          data: st.DataObject) -> None:
    point = np.array([[data.draw(st.floats(-0.5, 0.5, **finite)), data.draw(st.floats(-0.5, 0.5, **finite)), 1.0]])
    uv = _project(intrinsics, point)[0]
    scaled = intrinsics.scaled(factor)
    sx, sy = scaled.width / intrinsics.width, scaled.height / intrinsics.height
    # A pixel's centre maps to the centre of the same area: (u + 0.5) * s - 0.5.
    np.testing.assert_allclose(_project(scaled, point)[0], (uv + 0.5) * [sx, sy] - 0.5, atol=1e-6)
    u0, v0 = data.draw(st.integers(0, 50)), data.draw(st.integers(0, 50))
    np.testing.assert_allclose(_project(intrinsics.cropped(u0, v0, 10, 10), point)[0], uv - [u0, v0], atol=1e-6)


@given(st.floats(-1, 1, **finite), st.floats(-1, 1, **finite), st.floats(0, 0.5, **finite),
       st.floats(0.1, 3.0, **finite), st.floats(0.05, math.pi / 2 - 0.05, **finite),
       st.floats(-2 * math.pi, 2 * math.pi, **finite))
def test_look_at_gives_an_opencv_camera_aimed_at_the_target(x: float, y: float, z: float, distance: float,
                                                            elevation: float, azimuth: float) -> None:
    target = np.array([x, y, z])
    cam2table = look_at_cam2table(target, distance, elevation, azimuth)
    rotation, eye = cam2table[:3, :3], cam2table[:3, 3]
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-9)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(rotation[:, 2], (target - eye) / distance, atol=1e-9)  # z forward
    assert rotation[2, 0] == pytest.approx(0.0, abs=1e-9)  # x right: horizontal, no roll
    assert rotation[2, 1] < 0  # y down
    assert math.asin((eye - target)[2] / distance) == pytest.approx(elevation)
    # The target projects to the principal point.
    target_cam = transform_points(np.linalg.inv(cam2table), target[None])[0]
    np.testing.assert_allclose(target_cam, [0.0, 0.0, distance], atol=1e-9)


def test_look_at_and_intrinsics_reject_bad_values() -> None:
    with pytest.raises(InputError, match="elevation"):
        look_at_cam2table(np.zeros(3), 1.0, math.pi / 2, 0.0)
    with pytest.raises(InputError, match="distance"):
        look_at_cam2table(np.zeros(3), 0.0, 0.5, 0.0)
    with pytest.raises(InputError, match="focal"):
        CameraIntrinsics(640, 480, 0.0, 525.0, 319.5, 239.5)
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
    u, v = _project(intrinsics, point_cam[None])[0]
    proj = np.asarray(intrinsics.projection_matrix_gl(0.05, 6.0)).reshape(4, 4).T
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
