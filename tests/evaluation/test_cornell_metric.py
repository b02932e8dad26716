"""Cornell grasp metrics: rectangles, their overlap, the point metric, and the fitted camera."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from affordgrasp.errors import DegenerateCloudError, FitError, InputError
from affordgrasp.evaluation.cornell_metric import (
    PinholeCamera,
    fit_camera,
    organised_points,
    point_match,
    project_grasp,
    rectangle_centres_m,
    rectangle_match,
)
from affordgrasp.evaluation.rectangles import GraspRectangle, angle_difference_rad, rectangle_iou, wrap_angle_rad
from affordgrasp.geometry.camera import CameraIntrinsics
from affordgrasp.io.clouds import Cloud, read_cloud
from tests.datasets.fixtures import cornell_rectangle, write_cornell_cloud

rectangles = st.builds(
    GraspRectangle,
    st.tuples(st.floats(0.0, 640.0), st.floats(0.0, 480.0)),
    st.floats(-4.0, 4.0),
    st.floats(2.0, 200.0),
    st.floats(2.0, 100.0),
)
angles = st.floats(-20.0, 20.0)


def _moved(rect: GraspRectangle, turn_rad: float, shift_px: tuple[float, float]) -> GraspRectangle:
    """The rectangle after a rotation about the image origin and a translation."""
    c, s = math.cos(turn_rad), math.sin(turn_rad)
    corners = rect.corners() @ np.array([[c, s], [-s, c]]) + np.asarray(shift_px)
    return GraspRectangle.from_corners(corners)


# -------------------------------------------------------------------------------- rectangles

@given(angles)
def test_wrapped_angles_lie_in_the_half_open_interval(angle: float) -> None:
    wrapped = wrap_angle_rad(angle)
    assert -math.pi / 2 < wrapped <= math.pi / 2
    assert math.sin(2 * wrapped) == pytest.approx(math.sin(2 * angle), abs=1e-9)
    assert math.cos(2 * wrapped) == pytest.approx(math.cos(2 * angle), abs=1e-9)


def test_wrap_ends() -> None:
    assert wrap_angle_rad(math.pi / 2) == wrap_angle_rad(-math.pi / 2) == pytest.approx(math.pi / 2)
    assert wrap_angle_rad(-1e-300) == 0.0
    assert wrap_angle_rad(math.pi) == pytest.approx(0.0)


@given(angles, angles)
def test_angle_difference_is_symmetric_modulo_pi(a: float, b: float) -> None:
    d = angle_difference_rad(a, b)
    assert 0.0 <= d <= math.pi / 2 + 1e-12
    assert d == pytest.approx(angle_difference_rad(b, a), abs=1e-12)
    assert angle_difference_rad(a + math.pi, b) == pytest.approx(d, abs=1e-9)


def test_angle_difference_wraps_across_the_vertical() -> None:
    assert math.degrees(angle_difference_rad(math.radians(89), math.radians(-89))) == pytest.approx(2.0)


@given(rectangles)
def test_corners_round_trip(rect: GraspRectangle) -> None:
    back = GraspRectangle.from_corners(rect.corners())
    np.testing.assert_allclose(back.centre_px, rect.centre_px, atol=1e-9)
    assert back.width_px == pytest.approx(rect.width_px)
    assert back.height_px == pytest.approx(rect.height_px)
    assert angle_difference_rad(back.angle_rad, rect.angle_rad) < 1e-9


def test_from_corners_reads_the_data_set_convention() -> None:
    # As the data set draws a rectangle that closes at -40 degrees (three decimals per vertex).
    written = cornell_rectangle((300.0, 200.0), math.radians(-40), 50.0, 20.0)
    rect = GraspRectangle.from_corners(written.vertices_px)
    np.testing.assert_allclose(rect.centre_px, (300.0, 200.0), atol=1e-3)
    assert rect.width_px == pytest.approx(50.0, abs=1e-2)
    assert rect.height_px == pytest.approx(20.0, abs=1e-2)
    assert rect.angle_rad == pytest.approx(math.radians(-40), abs=1e-4)
    np.testing.assert_allclose(rect.corners(), written.vertices_px, atol=1e-3)


@given(cx=st.floats(0, 640), cy=st.floats(0, 480), angle=st.floats(-1.5, 1.5),
       width=st.floats(1, 200), height=st.floats(1, 100))
def test_from_corners_inverts_the_data_set_drawing(cx, cy, angle, width, height) -> None:
    written = cornell_rectangle((cx, cy), angle, width, height)
    rect = GraspRectangle.from_corners(written.vertices_px)
    np.testing.assert_allclose(rect.centre_px, (cx, cy), atol=2e-3)
    assert rect.width_px == pytest.approx(width, abs=3e-3)
    assert rect.height_px == pytest.approx(height, abs=3e-3)
    # The vertices are rounded to 1e-3 px, which turns a short opening edge the most.
    assert angle_difference_rad(rect.angle_rad, angle) < 1e-3 * (1 + 10 / width)
    assert -math.pi / 2 < rect.angle_rad <= math.pi / 2


def test_opposite_closing_directions_are_the_same_rectangle() -> None:
    a = GraspRectangle((10.0, 20.0), 0.3, 30.0, 10.0)
    b = GraspRectangle((10.0, 20.0), 0.3 + math.pi, 30.0, 10.0)
    assert a.angle_rad == pytest.approx(b.angle_rad)
    assert rectangle_iou(a, b) == pytest.approx(1.0)


@pytest.mark.parametrize("bad", [dict(width_px=0.0), dict(height_px=-1.0), dict(angle_rad=math.nan),
                                 dict(centre_px=(1.0, math.inf))])
def test_invalid_rectangles_are_input_errors(bad: dict) -> None:
    values = dict(centre_px=(1.0, 2.0), angle_rad=0.0, width_px=3.0, height_px=2.0) | bad
    with pytest.raises(InputError):
        GraspRectangle(**values)


def test_from_corners_rejects_a_wrong_shape() -> None:
    with pytest.raises(InputError, match=r"\(4, 2\)"):
        GraspRectangle.from_corners(np.zeros((3, 2)))


# -------------------------------------------------------------------------------------- IoU

def test_iou_known_values() -> None:
    square = GraspRectangle((0.0, 0.0), 0.0, 2.0, 2.0)
    assert rectangle_iou(square, GraspRectangle((1.0, 0.0), 0.0, 2.0, 2.0)) == pytest.approx(1 / 3)
    # a 2 x 1 bar and the same bar turned a quarter: they share 1 of 3
    assert rectangle_iou(GraspRectangle((0.0, 0.0), 0.0, 2.0, 1.0),
                         GraspRectangle((0.0, 0.0), math.pi / 2, 2.0, 1.0)) == pytest.approx(1 / 3)
    # a square and itself turned 45 degrees: the octagon over the star
    assert rectangle_iou(square, GraspRectangle((0.0, 0.0), math.pi / 4, 2.0, 2.0)) == pytest.approx(1 / math.sqrt(2))
    # a small square inside a large one
    assert rectangle_iou(square, GraspRectangle((0.2, -0.3), 0.4, 0.5, 0.5)) == pytest.approx(0.25 / 4)
    # touching along an edge
    assert rectangle_iou(square, GraspRectangle((2.0, 0.0), 0.0, 2.0, 2.0)) == pytest.approx(0.0, abs=1e-12)


@given(rectangles)
def test_iou_of_a_rectangle_with_itself_is_one(rect: GraspRectangle) -> None:
    assert rectangle_iou(rect, rect) == pytest.approx(1.0, abs=1e-9)


@given(rectangles, rectangles)
def test_iou_is_symmetric_and_bounded(a: GraspRectangle, b: GraspRectangle) -> None:
    iou = rectangle_iou(a, b)
    assert 0.0 <= iou <= 1.0
    assert iou == pytest.approx(rectangle_iou(b, a), abs=1e-9)


@given(rectangles, rectangles)
def test_iou_of_disjoint_rectangles_is_zero(a: GraspRectangle, b: GraspRectangle) -> None:
    reach = math.hypot(a.width_px, a.height_px) + math.hypot(b.width_px, b.height_px)
    far = GraspRectangle(a.centre_px + np.array([reach, 0.0]), b.angle_rad, b.width_px, b.height_px)
    assert rectangle_iou(a, far) == 0.0


@given(rectangles, rectangles, st.floats(-math.pi, math.pi), st.tuples(st.floats(-500, 500), st.floats(-500, 500)))
def test_iou_is_invariant_to_rigid_image_motion(a: GraspRectangle, b: GraspRectangle, turn: float,
                                                shift: tuple[float, float]) -> None:
    near = GraspRectangle(a.centre_px + 0.3 * (b.centre_px - a.centre_px), b.angle_rad, b.width_px, b.height_px)
    assert rectangle_iou(_moved(a, turn, shift), _moved(near, turn, shift)) == pytest.approx(
        rectangle_iou(a, near), abs=1e-7)


def test_rectangle_match_needs_both_overlap_and_direction() -> None:
    truth = GraspRectangle((100.0, 100.0), math.radians(80), 40.0, 20.0)
    others = [GraspRectangle((400.0, 400.0), 0.0, 40.0, 20.0)]
    # 25 degrees off and across the vertical: a match
    assert rectangle_match(GraspRectangle((102.0, 99.0), math.radians(-75), 40.0, 20.0), others + [truth])
    # 35 degrees off: overlapping but turned too far
    turned = GraspRectangle((100.0, 100.0), math.radians(115), 40.0, 20.0)
    assert rectangle_iou(turned, truth) > 0.25
    assert not rectangle_match(turned, [truth])
    assert rectangle_match(turned, [truth], max_angle_deg=40.0)
    # aligned but shifted by most of its width
    shifted = GraspRectangle((100.0 + 30 * math.cos(math.radians(80)), 100.0 + 30 * math.sin(math.radians(80))),
                             math.radians(80), 40.0, 20.0)
    assert rectangle_iou(shifted, truth) == pytest.approx(10 / 70)
    assert not rectangle_match(shifted, [truth])
    assert rectangle_match(shifted, [truth], min_iou=0.1)
    assert not rectangle_match(truth, [])


# ------------------------------------------------------------------------------ point metric

def test_point_match_within_tolerance_of_some_centre() -> None:
    truths = np.array([[0.5, 0.0, 0.7], [np.nan, np.nan, np.nan], [0.6, 0.1, 0.7]])
    assert point_match([0.508, 0.0, 0.7], truths)
    assert not point_match([0.5, 0.0, 0.712], truths)
    assert point_match([0.5, 0.0, 0.712], truths, tolerance_m=0.015)
    assert not point_match([0.5, 0.0, 0.7], truths[1:2])
    assert not point_match([0.5, 0.0, 0.7], np.empty((0, 3)))
    with pytest.raises(InputError):
        point_match([0.5, 0.0], truths)
    with pytest.raises(InputError):
        point_match([0.5, 0.0, 0.7], np.zeros((2, 2)))


def _index_cloud(points_m: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> Cloud:
    return Cloud(points_m, None, {"index": (rows * 640 + cols).astype(np.uint32)}, len(points_m), 1)


def test_rectangle_centres_take_the_nearest_valid_pixel() -> None:
    rows, cols = np.array([100, 100, 300]), np.array([200, 210, 400])
    points = np.array([[0.1, 0.2, 0.8], [0.11, 0.2, 0.8], [np.nan, np.nan, np.nan]])
    grid = organised_points(_index_cloud(points, rows, cols))
    assert grid.shape == (480, 640, 3)
    np.testing.assert_array_equal(grid[100, 210], points[1])
    assert np.isnan(grid[300, 400]).all() and np.isfinite(grid).all(axis=2).sum() == 2
    rects = [GraspRectangle((207.0, 101.0), 0.0, 20.0, 10.0),  # nearest: (row 100, col 210)
             GraspRectangle((202.0, 100.0), 0.0, 20.0, 10.0),  # nearest: (row 100, col 200)
             GraspRectangle((400.0, 300.0), 0.0, 20.0, 10.0)]  # no point within 10 px
    centres = rectangle_centres_m(rects, grid)
    np.testing.assert_array_equal(centres[:2], points[[1, 0]])
    assert np.isnan(centres[2]).all()
    assert rectangle_centres_m([], grid).shape == (0, 3)
    with pytest.raises(DegenerateCloudError):
        rectangle_centres_m(rects, np.full((4, 4, 3), np.nan))


def test_organised_points_need_the_index_field() -> None:
    with pytest.raises(InputError, match="index"):
        organised_points(Cloud(np.zeros((2, 3)), None, {}, 2, 1))


# ------------------------------------------------------------------------------------ camera

TRUE_K = CameraIntrinsics(640, 480, 585.0, 581.0, 318.5, 243.0)
# the data set's clouds are in a robot frame: a camera 1.2 m away, looking down at the table
CAMERA_TO_CLOUD = Rotation.from_euler("xyz", [-110.0, 4.0, -85.0], degrees=True).as_matrix()
CAMERA_IN_CLOUD_M = np.array([-0.35, 0.1, 1.2])


def _scene(rng: np.random.Generator, n: int = 4000, *, box: bool = True,
           jitter_px: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A table plane (farther up the image) with a box on it, seen by TRUE_K: (points in the
    cloud frame, rows, cols). Each point is seen up to ``jitter_px`` from the centre of the
    integer pixel it is labelled with."""
    rows, cols = rng.integers(0, 480, n), rng.integers(0, 640, n)
    depth = 1.0 / (0.9 + 0.4 * (rows - TRUE_K.cy) / TRUE_K.fy)  # 0.94-1.37 m
    if box:
        depth = np.where((cols > 250) & (cols < 400) & (rows > 180) & (rows < 300), depth - 0.08, depth)
    u, v = (np.column_stack([cols, rows]) + rng.uniform(-jitter_px, jitter_px, (n, 2))).T
    camera = np.column_stack([(u - TRUE_K.cx) / TRUE_K.fx * depth, (v - TRUE_K.cy) / TRUE_K.fy * depth, depth])
    return camera @ CAMERA_TO_CLOUD.T + CAMERA_IN_CLOUD_M, rows, cols


def test_fit_camera_recovers_intrinsics_and_pose_from_a_written_cloud(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    points, rows, cols = _scene(rng)
    path = write_cornell_cloud(tmp_path / "pcd0100.txt", points * 1000.0, rng.integers(0, 256, (len(points), 3),
                                                                                       dtype=np.uint8),
                               rows * 640 + cols)
    cloud = read_cloud(path, units="mm")
    camera = fit_camera(cloud)
    k = camera.intrinsics
    assert (k.width, k.height) == (640, 480)
    np.testing.assert_allclose([k.fx, k.fy, k.cx, k.cy], [TRUE_K.fx, TRUE_K.fy, TRUE_K.cx, TRUE_K.cy], atol=0.05)
    np.testing.assert_allclose(camera.cloud2cam[:3, :3], CAMERA_TO_CLOUD.T, atol=1e-5)
    np.testing.assert_allclose(camera.cloud2cam[:3, 3], -CAMERA_TO_CLOUD.T @ CAMERA_IN_CLOUD_M, atol=1e-5)
    np.testing.assert_allclose(camera.project(cloud.points_m), np.column_stack([cols, rows]), atol=0.01)


def test_fit_camera_tolerates_pixels_rounded_from_the_true_projection() -> None:
    points, rows, cols = _scene(np.random.default_rng(4), jitter_px=0.5)
    k = fit_camera(_index_cloud(points, rows, cols)).intrinsics
    np.testing.assert_allclose([k.fx, k.fy], [TRUE_K.fx, TRUE_K.fy], rtol=5e-3)
    np.testing.assert_allclose([k.cx, k.cy], [TRUE_K.cx, TRUE_K.cy], atol=1.0)


def test_fit_camera_refuses_a_plane() -> None:
    points, rows, cols = _scene(np.random.default_rng(5), box=False)
    with pytest.raises(DegenerateCloudError, match="plane"):
        fit_camera(_index_cloud(points, rows, cols))


def test_fit_camera_refuses_shuffled_and_mirrored_pixels() -> None:
    rng = np.random.default_rng(6)
    points, rows, cols = _scene(rng)
    with pytest.raises(FitError):
        fit_camera(_index_cloud(points, *rng.permutation(np.column_stack([rows, cols])).T))
    with pytest.raises(FitError, match="mirror"):
        fit_camera(_index_cloud(points, rows, 639 - cols))


def test_fit_camera_needs_points_and_the_index_field() -> None:
    with pytest.raises(InputError, match="index"):
        fit_camera(Cloud(np.ones((10, 3)), None, {}, 10, 1))
    with pytest.raises(DegenerateCloudError, match="at least 6"):
        fit_camera(_index_cloud(np.ones((3, 3)), np.arange(3), np.arange(3)))


def test_project_grasp_draws_the_opening_and_the_jaws() -> None:
    camera = PinholeCamera(TRUE_K, np.eye(4))
    across = project_grasp([0.0, 0.0, 0.5], [1.0, 0.0, 0.0], 0.05, camera, jaw_m=0.02)
    np.testing.assert_allclose(across.centre_px, [TRUE_K.cx, TRUE_K.cy])
    assert across.angle_rad == pytest.approx(0.0)
    assert across.width_px == pytest.approx(TRUE_K.fx * 0.05 / 0.5)
    assert across.height_px == pytest.approx(TRUE_K.fy * 0.02 / 0.5)
    down = project_grasp([0.0, 0.0, 0.5], [0.0, -2.0, 0.0], 0.05, camera, jaw_m=0.02)
    assert down.angle_rad == pytest.approx(math.pi / 2)
    assert down.width_px == pytest.approx(TRUE_K.fy * 0.05 / 0.5)
    assert down.height_px == pytest.approx(TRUE_K.fx * 0.02 / 0.5)
    with pytest.raises(InputError, match="line of sight"):
        project_grasp([0.0, 0.0, 0.5], [0.0, 0.0, 1.0], 0.05, camera)
    with pytest.raises(InputError, match="in front"):
        project_grasp([0.0, 0.0, -0.5], [1.0, 0.0, 0.0], 0.05, camera)


def test_projected_grasp_is_found_by_both_metrics_through_the_fitted_camera() -> None:
    rng = np.random.default_rng(7)
    points, rows, cols = _scene(rng, n=20_000)
    cloud = _index_cloud(points, rows, cols)
    camera = fit_camera(cloud)
    on_box = np.flatnonzero((cols > 300) & (cols < 350) & (rows > 220) & (rows < 260))[0]
    closing = CAMERA_TO_CLOUD @ np.array([np.cos(0.5), np.sin(0.5), 0.0])  # in the image plane
    rect = project_grasp(points[on_box], closing, 0.06, camera)
    # parallel to the image plane: the direction scaled by the two focal lengths
    assert rect.angle_rad == pytest.approx(math.atan2(TRUE_K.fy * np.sin(0.5), TRUE_K.fx * np.cos(0.5)), abs=1e-6)
    np.testing.assert_allclose(rect.centre_px, [cols[on_box], rows[on_box]], atol=1e-6)
    centres = rectangle_centres_m([rect], organised_points(cloud))
    assert point_match(points[on_box], centres)
    assert rectangle_match(rect, [GraspRectangle(rect.centre_px + 3.0, rect.angle_rad + 0.2, rect.width_px,
                                                 rect.height_px)])
