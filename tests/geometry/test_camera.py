"""Pinhole cameras: intrinsics, look-at poses, projection and back-projection."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from affordgrasp.errors import InputError
from affordgrasp.geometry.camera import (
    CameraIntrinsics,
    backproject,
    backproject_pixels,
    look_at_cam2table,
    project_points,
    transform_points,
)

from tests.geometry.strategies import finite, intrinsics_strategy

# A 640 x 480 camera with the Kinect v1 defaults.
VGA = CameraIntrinsics(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5)


@st.composite
def points_in_front(draw: st.DrawFn) -> np.ndarray:
    """(n, 3) camera-frame points, metres, 0.1-5 m in front of the camera."""
    n = draw(st.integers(1, 6))
    coordinates = st.floats(-2.0, 2.0, **finite)
    return np.array([[draw(coordinates), draw(coordinates), draw(st.floats(0.1, 5.0, **finite))]
                     for _ in range(n)])


@given(intrinsics_strategy, points_in_front())
def test_projection_is_the_camera_matrix_and_back_projection_returns_the_point(
        intrinsics: CameraIntrinsics, points_cam: np.ndarray) -> None:
    uv_px = project_points(points_cam, intrinsics)
    homogeneous = points_cam @ intrinsics.matrix.T
    np.testing.assert_allclose(uv_px, homogeneous[:, :2] / homogeneous[:, 2:], rtol=1e-12, atol=1e-9)
    back = backproject_pixels(uv_px, points_cam[:, 2], intrinsics)
    np.testing.assert_allclose(back, points_cam, rtol=1e-9, atol=1e-12)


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
    np.testing.assert_allclose(project_points(points, intrinsics)[0], [u, v], atol=1e-7)


def test_backproject_keeps_only_masked_pixels_with_readings() -> None:
    k = VGA.scaled(0.1)
    depth = np.full((k.height, k.width), 1.0)
    depth[0, :] = 0.0
    mask = np.zeros_like(depth, dtype=bool)
    mask[:2, :3] = True
    assert backproject(depth, mask, k).shape == (3, 3)
    with pytest.raises(InputError, match="expected depth and mask of shape"):
        backproject(depth[:-1], mask[:-1], k)


def test_projection_refuses_points_behind_the_camera_and_bad_shapes() -> None:
    with pytest.raises(InputError, match="in front of the camera"):
        project_points(np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 0.0]]), VGA)
    with pytest.raises(InputError, match=r"\(n, 3\)"):
        project_points(np.zeros(3), VGA)
    with pytest.raises(InputError, match=r"\(n, 2\) pixels and \(n,\) depths"):
        backproject_pixels(np.zeros((2, 2)), np.ones(3), VGA)


@given(intrinsics_strategy, st.floats(0.2, 3.0, **finite), st.data())
def test_scaled_and_cropped_intrinsics_keep_pixel_centres(intrinsics: CameraIntrinsics, factor: float,
                                                          data: st.DataObject) -> None:
    point = np.array([[data.draw(st.floats(-0.5, 0.5, **finite)), data.draw(st.floats(-0.5, 0.5, **finite)), 1.0]])
    uv = project_points(point, intrinsics)[0]
    scaled = intrinsics.scaled(factor)
    sx, sy = scaled.width / intrinsics.width, scaled.height / intrinsics.height
    # A pixel's centre maps to the centre of the same area: (u + 0.5) * s - 0.5.
    np.testing.assert_allclose(project_points(point, scaled)[0], (uv + 0.5) * [sx, sy] - 0.5, atol=1e-6)
    u0, v0 = data.draw(st.integers(0, 50)), data.draw(st.integers(0, 50))
    np.testing.assert_allclose(project_points(point, intrinsics.cropped(u0, v0, 10, 10))[0], uv - [u0, v0],
                               atol=1e-6)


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
    with pytest.raises(InputError, match="image size"):
        CameraIntrinsics(0, 480, 525.0, 525.0, 319.5, 239.5)
