"""Predicted grasps against the Cornell grasping data set's labels (Ardón 2018 thesis, 5.4).

For every image of the data set (Jiang, Moseson and Saxena, ICRA 2011):

1. *Camera*: a pinhole camera is fitted to the cloud, whose points carry their pixels
   (:func:`~affordgrasp.evaluation.cornell_metric.fit_camera`); its centre is the viewpoint.
2. *Segmentation*, geometry only
   (:func:`~affordgrasp.evaluation.scene_segmentation.segment_object`): the cloud shows the
   whole scene, one object on a table. The table is the support plane the pipeline's
   pre-processing finds (RANSAC, :func:`affordgrasp.preprocess.preprocess`); of the points
   between ``min_height_m`` and ``max_height_m`` above it, the largest Euclidean cluster
   (occupied cells of a ``cluster_voxel_m`` grid linked within ``link_radius_m``, connected
   components of that graph) is the object. The labelled rectangles are not used.
3. *Prediction*: the object's points go through the :class:`~affordgrasp.pipeline.Pipeline`
   with the plane as the support and the camera centre as the viewpoint. The grasp is the best
   region after the affordance constraint, or, when none is left after it, the best one
   before it; a view without any region is a miss.
4. *Scores*: the grasp is drawn in the image
   (:func:`~affordgrasp.evaluation.cornell_metric.project_grasp`: its grasp point between
   the fingers, closing axis and width). The *rectangle metric* compares that rectangle with
   the positive rectangles (IoU and angle). The *point metric* (thesis 5.4) takes the drawn
   rectangle's centre into 3-D exactly as the labelled centres are taken
   (:func:`~affordgrasp.evaluation.cornell_metric.rectangle_centres_m`: the cloud point at
   the nearest valid pixel) and asks whether it lies within ``tolerance_m`` of some positive
   rectangle's centre. Lifting both through the same cloud compares like with like, as the
   thesis measures "on the point cloud projection images": a labeller draws a rectangle
   where the grasp appears in the image, and the grasp point itself lies inside the object,
   below the surface the labelled centres land on.

Every image given counts (the thesis scored 65 images drawn at random): one whose cloud
cannot be used (missing, unreadable, no camera fits, nothing stands on the table) or whose
object yields no grasp is a miss of both metrics, reported with the stage that failed and
why.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp.datasets.cornell import CornellDataset, CornellSample, LabelledRectangle
from affordgrasp.errors import AffordGraspError, InputError
from affordgrasp.evaluation.cornell_metric import (
    DEFAULT_OPTIONS,
    CornellMetricOptions,
    GraspRectangle,
    PinholeCamera,
    fit_camera,
    nearest_distance_m,
    organised_points,
    project_grasp,
    rectangle_centres_m,
    rectangle_match,
)
from affordgrasp.evaluation.scene_segmentation import SegmentationOptions, segment_object
from affordgrasp.evaluation.tables import MISSING, Table, format_percent
from affordgrasp.geometry.scoring import RankedRegion
from affordgrasp.pipeline.core import Pipeline
from affordgrasp.progress import Progress

__all__ = [
    "STAGES",
    "THESIS_POINT_ACCURACY",
    "GraspEvaluation",
    "GraspEvaluationOptions",
    "ImageResult",
    "evaluate_cornell",
    "grasp_table",
    "image_table",
]

logger = logging.getLogger(__name__)

#: The thesis's point-metric accuracy on the Cornell data set (Ardón 2018, 5.4).
THESIS_POINT_ACCURACY = 0.88
#: Stages at which an image can fail, in the order they run.
STAGES = ("cloud", "camera", "segmentation", "pipeline", "regions", "projection")
#: Frame name of the poses: the data set's clouds are in the robot's base frame.
FRAME_ID = "robot"


@dataclass(frozen=True)
class GraspEvaluationOptions:
    """Thresholds of :func:`evaluate_cornell`: the metrics' (and the camera fit's), the
    segmentation's, and the seed of every image's random choices."""

    metric: CornellMetricOptions = DEFAULT_OPTIONS
    segmentation: SegmentationOptions = field(default_factory=SegmentationOptions)
    seed: int = 0


@dataclass(frozen=True, eq=False)
class ImageResult:
    """One image of the data set.

    Attributes
    ----------
    number
        The image's NNNN.
    object_label
        Its object, from ``z.txt`` (None if not listed).
    n_positives
        Positive rectangles the image has.
    rectangle
        The predicted grasp drawn in the image, or None when there is none.
    source
        ``"after"`` (the best region after the affordance constraint), ``"before"`` (the
        best before it, none being left after), or None.
    grasp_point_m
        (3,) the grasp point between the fingers, robot frame, metres, or None.
    centre_m
        (3,) the drawn rectangle's centre taken into 3-D through the cloud, or None (no
        rectangle, or no cloud point near its centre).
    distance_m
        From ``centre_m`` to the nearest positive rectangle's centre, metres, or None.
    point_hit, rectangle_hit
        The two metrics, against the positive rectangles.
    negative_hit
        The rectangle metric against the negative rectangles (a grasp labelled as bad).
    stage
        Where the image failed (one of :data:`STAGES`), None when it was scored.
    reason
        Why it failed, or a note on how it was scored (empty when there is nothing to say).
    """

    number: int
    object_label: str | None
    n_positives: int
    rectangle: GraspRectangle | None = None
    source: str | None = None
    grasp_point_m: NDArray[np.float64] | None = None
    centre_m: NDArray[np.float64] | None = None
    distance_m: float | None = None
    point_hit: bool = False
    rectangle_hit: bool = False
    negative_hit: bool = False
    stage: str | None = None
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        rect = self.rectangle
        return {
            "image": f"pcd{self.number:04d}", "object": self.object_label, "positives": self.n_positives,
            "stage": self.stage, "reason": self.reason, "source": self.source,
            "rectangle": None if rect is None else {
                "centre_px": rect.centre_px.tolist(), "angle_rad": rect.angle_rad, "width_px": rect.width_px,
                "height_px": rect.height_px},
            "grasp_point_m": None if self.grasp_point_m is None else self.grasp_point_m.tolist(),
            "centre_m": None if self.centre_m is None else self.centre_m.tolist(),
            "distance_m": self.distance_m,
            "point_hit": self.point_hit, "rectangle_hit": self.rectangle_hit, "negative_hit": self.negative_hit,
        }


@dataclass(frozen=True, eq=False)
class GraspEvaluation:
    """Every image's result and the totals; accuracies count every image (a failed one is a
    miss)."""

    images: tuple[ImageResult, ...]
    options: GraspEvaluationOptions

    @property
    def n_images(self) -> int:
        return len(self.images)

    @property
    def n_scored(self) -> int:
        """Images with a predicted grasp drawn in the image."""
        return sum(r.stage is None for r in self.images)

    @property
    def point_hits(self) -> int:
        return sum(r.point_hit for r in self.images)

    @property
    def rectangle_hits(self) -> int:
        return sum(r.rectangle_hit for r in self.images)

    @property
    def point_accuracy(self) -> float | None:
        """Share of the images the point metric finds right, None without images."""
        return self.point_hits / self.n_images if self.images else None

    @property
    def rectangle_accuracy(self) -> float | None:
        return self.rectangle_hits / self.n_images if self.images else None

    @property
    def failures(self) -> Mapping[str, int]:
        """Stage -> images that failed there (stages without failures left out)."""
        counts = Counter(r.stage for r in self.images if r.stage is not None)
        return {stage: counts[stage] for stage in STAGES if stage in counts}

    def to_dict(self) -> dict[str, Any]:
        metric = self.options.metric
        return {
            "images": self.n_images, "scored": self.n_scored,
            "point": {"hits": self.point_hits, "accuracy": self.point_accuracy, "tolerance_m": metric.tolerance_m,
                      "thesis": THESIS_POINT_ACCURACY},
            "rectangle": {"hits": self.rectangle_hits, "accuracy": self.rectangle_accuracy,
                          "min_iou": metric.min_iou, "max_angle_deg": metric.max_angle_deg},
            "failures": dict(self.failures),
            "per_image": [r.to_dict() for r in self.images],
        }


def _labelled(rectangles: Sequence[LabelledRectangle]) -> list[GraspRectangle]:
    """The data set's rectangles as metric rectangles; a degenerate one (zero width or
    height, which no gripper draws) is left out."""
    out = []
    for rect in rectangles:
        try:
            out.append(GraspRectangle.from_corners(rect.vertices_px))
        except InputError as exc:
            logger.debug("labelled rectangle %s left out: %s", rect.vertices_px, exc)
    return out


def _best_region(before: Sequence[RankedRegion], after: Sequence[RankedRegion]) -> tuple[RankedRegion, str] | None:
    if after:
        return after[0], "after"
    if before:
        return before[0], "before"
    return None


def _score_image(sample: CornellSample, pipeline: Pipeline, options: GraspEvaluationOptions) -> ImageResult:
    """One image through camera, segmentation, pipeline and both metrics."""
    base = {"number": sample.number, "object_label": sample.object_label, "n_positives": len(sample.positives)}

    def failed(stage: str, reason: str) -> ImageResult:
        logger.info("pcd%04d: %s: %s", sample.number, stage, reason)
        return ImageResult(**base, stage=stage, reason=reason)

    rng = np.random.default_rng([options.seed, sample.number])
    try:
        cloud = sample.load_cloud()
        grid = organised_points(cloud)
    except AffordGraspError as exc:
        return failed("cloud", str(exc))
    try:
        camera = fit_camera(cloud, options=options.metric)
    except AffordGraspError as exc:
        return failed("camera", str(exc))
    viewpoint = _camera_centre(camera)
    try:
        segment = segment_object(cloud.points_m, viewpoint_m=viewpoint, options=options.segmentation, rng=rng)
    except AffordGraspError as exc:
        return failed("segmentation", str(exc))
    colors = None if cloud.colors_rgb is None else cloud.colors_rgb[segment.indices]
    try:
        result = pipeline.predict(cloud.points_m[segment.indices], colors_rgb=colors, viewpoint=viewpoint,
                                  support_plane=segment.support_plane, frame_id=FRAME_ID,
                                  name=f"pcd{sample.number:04d}", rng=rng)
    except AffordGraspError as exc:
        return failed("pipeline", str(exc))
    best = _best_region(result.grasps.before, result.grasps.after)
    if best is None:
        return failed("regions", "expected a grasp region on the object, got none before or after the affordance "
                                 "constraint")
    region, source = best
    pose = region.pose
    try:
        rect = project_grasp(pose.grasp_point_m, pose.closing_axis, pose.width_m, camera, jaw_m=options.metric.jaw_m)
    except InputError as exc:
        return failed("projection", str(exc))
    metric = options.metric
    positives, negatives = _labelled(sample.positives), _labelled(sample.negatives)
    # one nearest-pixel search for the drawn centre and the labelled ones
    centres = rectangle_centres_m([rect, *positives], grid, max_distance_px=metric.max_centre_distance_px)
    centre, truths = centres[0], centres[1:]
    lifted = bool(np.all(np.isfinite(centre)))
    distance = nearest_distance_m(centre, truths) if lifted else None
    notes = [] if positives else ["no positive rectangles"]
    if source == "before":
        notes.append("no region after the affordance constraint: the best one before it")
    if not lifted:
        notes.append(f"no cloud point within {metric.max_centre_distance_px:g} px of the drawn centre")
    return ImageResult(
        **base, rectangle=rect, source=source, grasp_point_m=np.array(pose.grasp_point_m),
        centre_m=centre if lifted else None, distance_m=distance,
        point_hit=distance is not None and distance <= metric.tolerance_m,
        rectangle_hit=rectangle_match(rect, positives, min_iou=metric.min_iou, max_angle_deg=metric.max_angle_deg),
        negative_hit=rectangle_match(rect, negatives, min_iou=metric.min_iou, max_angle_deg=metric.max_angle_deg),
        reason="; ".join(notes))


def _camera_centre(camera: PinholeCamera) -> NDArray[np.float64]:
    """(3,) the camera's centre in the cloud frame, metres."""
    rotation, translation = camera.cloud2cam[:3, :3], camera.cloud2cam[:3, 3]
    return -rotation.T @ translation


def evaluate_cornell(dataset: CornellDataset, pipeline: Pipeline, *,
                     options: GraspEvaluationOptions = GraspEvaluationOptions(), limit: int | None = None,
                     progress: Progress | None = None) -> GraspEvaluation:
    """Thesis 5.4: the pipeline's grasps on the Cornell images, by both metrics.

    Parameters
    ----------
    dataset
        From :func:`~affordgrasp.datasets.cornell.read_cornell`.
    pipeline
        Reads metres: its ``options.preprocess.units`` is ``"m"`` or ``"auto"``.
    options
        Thresholds and the seed; each image draws from its own generator, seeded by
        ``(seed, image number)``, so a result does not depend on which images run with it.
    limit
        Only the first ``limit`` images (all when None).
    progress
        Called as ``progress("evaluating grasps", done, total)`` after each image.

    Raises
    ------
    InputError
        The pipeline expects centimetres or millimetres, or ``limit`` is below 1.
    """
    units = pipeline.options.preprocess.units
    if units not in ("m", "auto"):
        raise InputError(f"expected a pipeline reading metres (preprocess units 'm' or 'auto'), got {units!r}")
    if limit is not None and limit < 1:
        raise InputError(f"expected limit >= 1 or None, got {limit}")
    samples = dataset.samples if limit is None else dataset.samples[:limit]
    results = []
    for done, sample in enumerate(samples, start=1):
        results.append(_score_image(sample, pipeline, options))
        if progress is not None:
            progress("evaluating grasps", done, len(samples))
    evaluation = GraspEvaluation(tuple(results), options)
    logger.info("grasps on %d Cornell images: point %d, rectangle %d hits, %d failed",
                evaluation.n_images, evaluation.point_hits, evaluation.rectangle_hits,
                evaluation.n_images - evaluation.n_scored)
    return evaluation


def grasp_table(evaluation: GraspEvaluation) -> Table:
    """Thesis 5.4: each metric's accuracy over every image, beside the thesis's figure, and the
    share of images with a predicted grasp."""
    metric = evaluation.options.metric
    n = evaluation.n_images
    rows = (
        (f"point: centre within {1e3 * metric.tolerance_m:g} mm of a positive rectangle's centre",
         format_percent(evaluation.point_accuracy), format_percent(THESIS_POINT_ACCURACY)),
        (f"rectangle: IoU >= {100 * metric.min_iou:g} % and angle <= {metric.max_angle_deg:g} deg "
         "with a positive rectangle", format_percent(evaluation.rectangle_accuracy), MISSING),
        ("images with a predicted grasp", format_percent(evaluation.n_scored / n if n else None), MISSING),
    )
    return Table(f"Grasps on {n} Cornell images (Ardón 2018, section 5.4)", ("metric", "ours", "thesis"), rows)


def _cell(value: float | None, scale: float = 1.0, digits: int = 1) -> str:
    return MISSING if value is None else f"{scale * value:.{digits}f}"


def image_table(evaluation: GraspEvaluation) -> Table:
    """One row per image: the metrics, the drawn rectangle (pixels, degrees) and the distance
    of its 3-D centre to the nearest positive centre (millimetres)."""
    rows = []
    for r in evaluation.images:
        rect = r.rectangle
        rows.append((f"pcd{r.number:04d}", r.object_label or MISSING, r.stage or "scored", r.source or MISSING,
                     str(int(r.point_hit)), str(int(r.rectangle_hit)), str(int(r.negative_hit)),
                     _cell(r.distance_m, 1e3),
                     *((MISSING,) * 5 if rect is None else
                       (_cell(rect.centre_px[0]), _cell(rect.centre_px[1]), _cell(math.degrees(rect.angle_rad)),
                        _cell(rect.width_px), _cell(rect.height_px))),
                     r.reason or MISSING))
    return Table(f"Grasps per Cornell image ({evaluation.n_images})",
                 ("image", "object", "stage", "region", "point_hit", "rectangle_hit", "negative_hit", "distance_mm",
                  "centre_x_px", "centre_y_px", "angle_deg", "width_px", "height_px", "reason"), tuple(rows))
