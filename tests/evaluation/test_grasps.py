"""Grasps on Cornell-format scenes: geometric segmentation, both metrics, per-image failures.

The scenes are rendered by ray casting: a table (z = 0 of the cloud frame, as a robot's base
frame) seen from 0.7 m by a pinhole camera tilted about 12 degrees from straight down, and a
box standing on it. Each cloud holds every second pixel's point with its ``index``, in
millimetres, as the data set publishes them. Labels are placed from the box's known pose.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from affordgrasp.datasets.annotations import builtin_knowledge_base
from affordgrasp.datasets.cornell import read_cornell
from affordgrasp.errors import DegenerateCloudError, InputError
from affordgrasp.evaluation.grasps import (
    THESIS_POINT_ACCURACY,
    GraspEvaluation,
    GraspEvaluationOptions,
    evaluate_cornell,
    grasp_table,
    image_table,
)
from affordgrasp.evaluation.scene_segmentation import SegmentationOptions, segment_object
from affordgrasp.geometry.camera import CameraIntrinsics
from affordgrasp.pipeline.core import Pipeline, PipelineOptions
from tests.datasets.fixtures import CornellRect, cornell_rectangle, write_cornell_cloud, write_png, write_rectangles

K = CameraIntrinsics(640, 480, 575.0, 575.0, 319.5, 239.5)
CAMERA_CENTRE_M = np.array([0.03, -0.15, 0.7])
TABLE_RGB, BOX_RGB = (225, 225, 220), (200, 40, 30)
JAW_M = 0.02  # labelled plate length


def _camera_axes() -> np.ndarray:
    """(3, 3) the camera's x (right), y (down), z (forward) axes as columns, in the cloud frame;
    the camera looks at the origin."""
    forward = -CAMERA_CENTRE_M / np.linalg.norm(CAMERA_CENTRE_M)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return np.column_stack([right, np.cross(forward, right), forward])


AXES = _camera_axes()


def project(points_m: np.ndarray) -> np.ndarray:
    """(n, 2) pixels (x, y) of (n, 3) cloud-frame points seen by the scene's camera."""
    camera = (np.atleast_2d(points_m) - CAMERA_CENTRE_M) @ AXES
    return np.column_stack([K.fx * camera[:, 0] / camera[:, 2] + K.cx, K.fy * camera[:, 1] / camera[:, 2] + K.cy])


@dataclass(frozen=True)
class Box:
    """A box turned by ``yaw_rad`` about z; its centre and half-sizes in metres."""

    centre_m: tuple[float, float, float]
    half_m: tuple[float, float, float]
    yaw_rad: float

    @property
    def rotation(self) -> np.ndarray:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def slabs(self, origin: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ray parameters where each ray enters and leaves the box (enter > leave: a miss)."""
        o = (origin - np.asarray(self.centre_m)) @ self.rotation
        d = directions @ self.rotation
        half = np.asarray(self.half_m)
        with np.errstate(divide="ignore", invalid="ignore"):
            low, high = (-half - o) / d, (half - o) / d
        return np.nanmax(np.minimum(low, high), axis=1), np.nanmin(np.maximum(low, high), axis=1)

    def inside_xy(self, points_m: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """Which (n, 3) points lie over the box's footprint, grown by ``margin_m``."""
        local = (points_m - np.asarray(self.centre_m)) @ self.rotation
        return np.all(np.abs(local[:, :2]) < np.asarray(self.half_m)[:2] + margin_m, axis=1)


BOX = Box((0.0, 0.0, 0.03), (0.04, 0.025, 0.03), 0.3)
OTHER_BOX = Box((-0.03, 0.04, 0.035), (0.045, 0.03, 0.035), -0.6)


@dataclass(frozen=True)
class Scene:
    points_m: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    on_object: np.ndarray


def render(objects: tuple[Box, ...] = (BOX,), *, pit: Box | None = None, stride: int = 2,
           rng: np.random.Generator) -> Scene:
    """Ray-cast every ``stride``-th pixel onto the table (with ``pit`` cut into it) and the
    boxes; 1 mm of depth noise along each ray keeps every point on its pixel's ray."""
    rows, cols = (a.ravel() for a in np.mgrid[0:K.height:stride, 0:K.width:stride])
    rays = np.column_stack([(cols - K.cx) / K.fx, (rows - K.cy) / K.fy, np.ones(len(rows))]) @ AXES.T
    depth = -CAMERA_CENTRE_M[2] / rays[:, 2]
    if pit is not None:
        floor = pit.inside_xy(CAMERA_CENTRE_M + depth[:, None] * rays)
        depth = np.where(floor, pit.slabs(CAMERA_CENTRE_M, rays)[1], depth)
    on_object = np.zeros(len(rows), dtype=bool)
    for box in objects:
        enter, leave = box.slabs(CAMERA_CENTRE_M, rays)
        hit = (enter <= leave) & (enter > 0) & (enter < depth)
        depth, on_object = np.where(hit, enter, depth), on_object | hit
    depth = depth + rng.normal(0.0, 0.001, len(depth))
    return Scene(CAMERA_CENTRE_M + depth[:, None] * rays, rows, cols, on_object)


def grasp_label(box: Box, *, axis: int = 1, shift_px: tuple[float, float] = (0.0, 0.0),
                turn_rad: float = 0.0) -> CornellRect:
    """A rectangle on the box's centre closing along its ``axis`` (0: long side, 1: short),
    opened 40 % wider than the box, moved by ``shift_px`` and turned by ``turn_rad``."""
    centre = np.asarray(box.centre_m)
    half = box.half_m[axis] * box.rotation[:, axis]
    ends = project(np.stack([centre - half, centre + half]))
    opening = ends[1] - ends[0]
    plate = project(np.stack([centre, centre + JAW_M * box.rotation[:, 1 - axis]]))
    return cornell_rectangle(tuple(project(centre)[0] + np.asarray(shift_px)),
                             math.atan2(opening[1], opening[0]) + turn_rad, 1.4 * float(np.hypot(*opening)),
                             float(np.hypot(*(plate[1] - plate[0]))))


def write_scene(root: Path, number: int, scene: Scene | None, positives: Sequence[CornellRect],
                negatives: Sequence[CornellRect] = ()) -> None:
    """``pcdNNNN{r.png,.txt,cpos.txt,cneg.txt}`` in folder ``NN`` (no cloud when ``scene`` is None)."""
    folder = root / f"{number // 100:02d}"
    image = np.full((K.height, K.width, 3), TABLE_RGB, dtype=np.uint8)
    if scene is not None:
        colors = np.where(scene.on_object[:, None], BOX_RGB, TABLE_RGB).astype(np.uint8)
        image[scene.rows, scene.cols] = colors
        write_cornell_cloud(folder / f"pcd{number:04d}.txt", 1000.0 * scene.points_m, colors,
                            scene.rows * K.width + scene.cols)
    write_png(folder / f"pcd{number:04d}r.png", image)
    write_rectangles(folder / f"pcd{number:04d}cpos.txt", tuple(positives))
    write_rectangles(folder / f"pcd{number:04d}cneg.txt", tuple(negatives))


def pipeline(units: str = "m") -> Pipeline:
    """The built-in knowledge base, clouds in ``units``, and grasps that do not hinge on the
    box's affordances: whether a box is to contain is close to even odds from its shape
    alone, and a container is grasped on its sides, which a camera above sees edge-on. Only
    objects to wear are grasped on the band here, and a box is never worn."""
    defaults = PipelineOptions()
    options = dataclasses.replace(defaults, preprocess=dataclasses.replace(defaults.preprocess, units=units),
                                  scoring=dataclasses.replace(defaults.scoring, contain_affordance="to_wear"))
    return Pipeline(builtin_knowledge_base(), options=options)


def table_label(shift_px: tuple[float, float]) -> CornellRect:
    """A rectangle on the bare table, ``shift_px`` from the box's image centre."""
    return cornell_rectangle(tuple(project(np.asarray(BOX.centre_m))[0] + np.asarray(shift_px)), 0.4, 60.0, 20.0)


# ------------------------------------------------------------------------------- segmentation

def test_segmentation_keeps_the_box_and_drops_the_table() -> None:
    scene = render(rng=np.random.default_rng(0))
    segment = segment_object(scene.points_m, viewpoint_m=CAMERA_CENTRE_M, rng=np.random.default_rng(1))
    np.testing.assert_allclose(segment.support_plane.normal, [0.0, 0.0, 1.0], atol=0.01)
    assert abs(segment.support_plane.offset_m) < 0.002
    object_points = np.flatnonzero(scene.on_object & (scene.points_m[:, 2] > 0.012))
    assert scene.on_object[segment.indices].all()  # not one table point
    assert np.isin(object_points, segment.indices).mean() > 0.99
    assert segment.n_clusters == 1


def test_segmentation_takes_the_largest_cluster_and_ignores_nan_rows() -> None:
    small = Box((0.15, -0.1, 0.02), (0.015, 0.015, 0.02), 0.0)
    scene = render((BOX, small), rng=np.random.default_rng(2))
    points = scene.points_m.copy()
    points[::50] = np.nan
    segment = segment_object(points, viewpoint_m=CAMERA_CENTRE_M, rng=np.random.default_rng(3))
    assert segment.n_clusters == 2
    assert BOX.inside_xy(points[segment.indices], margin_m=0.003).all()
    assert not small.inside_xy(points[segment.indices], margin_m=0.003).any()
    assert np.all(np.isfinite(points[segment.indices]))


PIT = Box((0.0, 0.0, -0.03), (0.06, 0.05, 0.03), 0.2)


def test_segmentation_fails_without_an_object_on_the_table() -> None:
    # nothing above the table: it is not seen as one
    scene = render((), pit=PIT, rng=np.random.default_rng(4))
    with pytest.raises(DegenerateCloudError, match="expected a table"):
        segment_object(scene.points_m, viewpoint_m=CAMERA_CENTRE_M, rng=np.random.default_rng(5))
    # a peg too thin to be the object
    scene = render((Box((0.0, 0.0, 0.01), (0.004, 0.004, 0.01), 0.0),), rng=np.random.default_rng(6))
    with pytest.raises(DegenerateCloudError, match="above the table"):
        segment_object(scene.points_m, viewpoint_m=CAMERA_CENTRE_M, rng=np.random.default_rng(7))
    # a cloud of points filling a cube holds no plane
    with pytest.raises(DegenerateCloudError, match="expected a table"):
        segment_object(np.random.default_rng(8).uniform(-0.1, 0.1, (2000, 3)), viewpoint_m=[0.0, 0.0, 1.0],
                       rng=np.random.default_rng(9))


def test_segmentation_options_are_checked() -> None:
    with pytest.raises(InputError, match="min_height_m"):
        SegmentationOptions(min_height_m=0.6)
    with pytest.raises(InputError, match="link_radius_m"):
        SegmentationOptions(cluster_voxel_m=0.02)


# ------------------------------------------------------------------------------- evaluation


def write_scenes(root: Path, *, seed: int = 0) -> None:
    """Six images: 0100 labelled right, 0101 labelled at the right centre but closing the
    other way, 0102 labelled on the bare table, 0103 with its pixel indices shuffled (no
    camera sees the points there), 0104 a pit in the table (nothing stands on it), 0105
    without a cloud."""
    rng = np.random.default_rng(seed)
    box = render((BOX,), rng=rng)
    write_scene(root, 100, box, [grasp_label(BOX), grasp_label(BOX, shift_px=(3.0, -2.0), turn_rad=0.15)],
                [table_label((170.0, 40.0))])
    write_scene(root, 101, render((OTHER_BOX,), rng=rng), [grasp_label(OTHER_BOX, axis=0)])
    write_scene(root, 102, box, [table_label((-150.0, 60.0)), table_label((140.0, -90.0))])
    order = rng.permutation(len(box.rows))
    write_scene(root, 103, dataclasses.replace(box, rows=box.rows[order], cols=box.cols[order]), [grasp_label(BOX)])
    write_scene(root, 104, render((), pit=PIT, rng=rng), [grasp_label(BOX)])
    write_scene(root, 105, None, [grasp_label(BOX)])
    (root / "z.txt").write_text("".join(f"{n:04d} {n - 99} box\n" for n in range(100, 106)), encoding="ascii")


@pytest.fixture(scope="module")
def evaluation(tmp_path_factory: pytest.TempPathFactory) -> GraspEvaluation:
    root = tmp_path_factory.mktemp("cornell")
    write_scenes(root)
    seen: list[tuple[str, int, int]] = []
    result = evaluate_cornell(read_cornell(root), pipeline(), progress=lambda *a: seen.append(a))
    assert seen == [("evaluating grasps", k, 6) for k in range(1, 7)]
    return result


def test_a_grasp_on_the_labelled_centre_hits_both_metrics(evaluation: GraspEvaluation) -> None:
    image = evaluation.images[0]
    assert image.number == 100 and image.stage is None and image.source == "after"
    assert image.point_hit and image.rectangle_hit and not image.negative_hit
    assert image.distance_m < evaluation.options.metric.tolerance_m
    # the grasp is drawn on the box's centre, closing across its short side
    np.testing.assert_allclose(image.rectangle.centre_px, project(np.asarray(BOX.centre_m))[0], atol=6.0)
    label = grasp_label(BOX)
    assert abs(math.remainder(image.rectangle.angle_rad - label.angle_rad, math.pi)) < math.radians(10)
    # the grasp point lies inside the box, the lifted centre on its top face
    assert BOX.inside_xy(image.grasp_point_m[None])[0] and 0.0 < image.grasp_point_m[2] < 0.06
    assert image.centre_m[2] == pytest.approx(0.06, abs=0.004)


def test_the_right_centre_closing_the_wrong_way_hits_only_the_point_metric(evaluation: GraspEvaluation) -> None:
    image = evaluation.images[1]
    assert image.stage is None
    assert image.point_hit and not image.rectangle_hit


def test_labels_on_the_bare_table_are_missed(evaluation: GraspEvaluation) -> None:
    image = evaluation.images[2]
    assert image.stage is None and image.rectangle is not None
    assert not image.point_hit and not image.rectangle_hit
    assert image.distance_m > 0.05
    # the cloud of image 0100: the grasp is on the box, wherever the labels are
    np.testing.assert_allclose(image.rectangle.centre_px, project(np.asarray(BOX.centre_m))[0], atol=6.0)


def test_unusable_clouds_are_reported_per_image(evaluation: GraspEvaluation) -> None:
    stages = {r.number: r.stage for r in evaluation.images[3:]}
    assert stages == {103: "camera", 104: "segmentation", 105: "cloud"}
    for r in evaluation.images[3:]:
        assert r.reason and r.rectangle is None and not (r.point_hit or r.rectangle_hit)
    assert "pinhole" in evaluation.images[3].reason
    assert "table" in evaluation.images[4].reason
    assert "pcd0105" in evaluation.images[5].reason
    assert evaluation.failures == {"cloud": 1, "camera": 1, "segmentation": 1}


def test_totals_count_every_image(evaluation: GraspEvaluation) -> None:
    assert (evaluation.n_images, evaluation.n_scored) == (6, 3)
    assert (evaluation.point_hits, evaluation.rectangle_hits) == (2, 1)
    assert evaluation.point_accuracy == pytest.approx(2 / 6)
    assert evaluation.rectangle_accuracy == pytest.approx(1 / 6)
    payload = evaluation.to_dict()
    assert payload["point"] == {"hits": 2, "accuracy": pytest.approx(2 / 6), "tolerance_m": 0.01,
                                "thesis": THESIS_POINT_ACCURACY}
    assert [p["image"] for p in payload["per_image"]] == [f"pcd{n:04d}" for n in range(100, 106)]


def test_tables(evaluation: GraspEvaluation) -> None:
    table = grasp_table(evaluation)
    assert table.columns == ("metric", "ours", "thesis")
    assert [row[1:] for row in table.rows] == [("33.3 %", "88.0 %"), ("16.7 %", "-"), ("50.0 %", "-")]
    assert "10 mm" in table.rows[0][0] and "30 deg" in table.rows[1][0]
    per_image = image_table(evaluation)
    assert len(per_image.rows) == 6
    row = dict(zip(per_image.columns, per_image.rows[0]))
    assert (row["image"], row["stage"], row["point_hit"], row["rectangle_hit"]) == ("pcd0100", "scored", "1", "1")
    assert float(row["distance_mm"]) < 10.0
    assert dict(zip(per_image.columns, per_image.rows[4]))["stage"] == "segmentation"


@pytest.fixture(scope="module")
def one_image(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Image 0100 of :func:`write_scenes` alone, rendered from the same generator state."""
    root = tmp_path_factory.mktemp("one")
    write_scene(root, 100, render((BOX,), rng=np.random.default_rng(0)), [grasp_label(BOX)])
    return root


def test_results_do_not_depend_on_the_images_run_with_them(one_image: Path, evaluation: GraspEvaluation) -> None:
    alone = evaluate_cornell(read_cornell(one_image), pipeline())
    assert alone.n_images == 1
    np.testing.assert_array_equal(alone.images[0].rectangle.corners(), evaluation.images[0].rectangle.corners())


class _Thinned(Pipeline):
    """The test pipeline, its regions after (and, with ``before``, before) the affordance
    constraint dropped."""

    def __init__(self, *, before: bool) -> None:
        base = pipeline()
        super().__init__(base.kb, options=base.options)
        self.drop_before = before

    def predict(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        result = super().predict(*args, **kwargs)
        grasps = dataclasses.replace(result.grasps, after=(), before=() if self.drop_before else result.grasps.before)
        return dataclasses.replace(result, grasps=grasps)


def test_without_regions_after_the_constraint_the_best_before_it_is_scored(one_image: Path) -> None:
    image = evaluate_cornell(read_cornell(one_image), _Thinned(before=False)).images[0]
    assert image.stage is None and image.source == "before" and "before it" in image.reason
    assert image.point_hit  # the densest region is the top of the box here too


def test_a_view_without_any_region_is_a_miss(one_image: Path) -> None:
    evaluation = evaluate_cornell(read_cornell(one_image), _Thinned(before=True))
    image = evaluation.images[0]
    assert (image.stage, image.source, image.rectangle) == ("regions", None, None)
    assert not (image.point_hit or image.rectangle_hit)
    assert evaluation.point_accuracy == 0.0 and evaluation.failures == {"regions": 1}


def test_the_pipeline_must_read_metres(tmp_path: Path) -> None:
    write_scene(tmp_path, 100, None, [grasp_label(BOX)])
    with pytest.raises(InputError, match="metres"):
        evaluate_cornell(read_cornell(tmp_path), pipeline("mm"))
    with pytest.raises(InputError, match="limit"):
        evaluate_cornell(read_cornell(tmp_path), pipeline(), limit=0)
    assert GraspEvaluationOptions().segmentation == SegmentationOptions()
