"""Predicted grasps against the Cornell grasping data set's labels (Ardón 2018 thesis, 5.4).

For every image of the data set (Jiang, Moseson and Saxena, ICRA 2011):

1. *Camera*: a pinhole camera is fitted to the cloud, whose points carry their pixels
   (:func:`~affordgrasp.evaluation.cornell_metric.fit_camera`); its centre is the viewpoint.
2. *Segmentation*, geometry only (:func:`segment_object`): the cloud shows the whole scene,
   one object on a table. The table is the support plane the pipeline's pre-processing finds
   (RANSAC, :func:`affordgrasp.preprocess.steps.preprocess`); of the points between
   ``min_height_m`` and ``max_height_m`` above it, the largest Euclidean cluster (occupied
   cells of a ``cluster_voxel_m`` grid linked within ``link_radius_m``, connected components
   of that graph) is the object. The labelled rectangles are not used.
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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp.datasets.cornell import CornellDataset, CornellSample, LabelledRectangle
from affordgrasp.errors import AffordGraspError, DegenerateCloudError, InputError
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
from affordgrasp.evaluation.tables import MISSING, Table, format_percent
from affordgrasp.geometry.triangulation import close_pairs
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.preprocess import PreprocessOptions, preprocess
from affordgrasp.pipeline.core import Pipeline, RankedRegion

__all__ = [
    "STAGES",
    "THESIS_POINT_ACCURACY",
    "GraspEvaluation",
    "GraspEvaluationOptions",
    "ImageResult",
    "ObjectSegment",
    "SegmentationOptions",
    "evaluate_cornell",
    "grasp_table",
    "image_table",
    "segment_object",
]

logger = logging.getLogger(__name__)

#: The thesis's point-metric accuracy on the Cornell data set (Ardón 2018, 5.4).
THESIS_POINT_ACCURACY = 0.88
#: Stages at which an image can fail, in the order they run.
STAGES = ("cloud", "camera", "segmentation", "pipeline", "regions", "projection")
#: Frame name of the poses: the data set's clouds are in the robot's base frame.
FRAME_ID = "robot"
Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class SegmentationOptions:
    """Thresholds of :func:`segment_object`.

    Attributes
    ----------
    plane_distance_m
        Half-width of the band around a RANSAC plane holding its inliers, metres.
    ransac_iterations, ransac_score_points
        Plane hypotheses, and the most points that score them (as in
        :class:`~affordgrasp.preprocess.steps.PreprocessOptions`).
    min_plane_fraction
        Least share of the scene's points the table must hold.
    min_viewpoint_side_fraction
        Share of the points off the table that must lie on the camera's side of it. Lower
        than for an object's crop: in a whole scene the floor beyond the table's edge lies
        below the table, so only the largest plane seen from above is asked for.
    max_scene_extent_m
        Largest extent of the whole scene, metres (the unit check of the pre-processing).
    min_height_m
        Points less than this above the table are the table (sensor noise), metres.
    max_height_m
        Points more than this above the table are background (walls, the robot), metres;
        well above the household objects of the data set.
    link_radius_m
        Points closer than this are one cluster, metres: several pixel spacings of a Kinect
        at a metre, since on an object's steep sides, seen almost edge-on from above,
        neighbouring pixels lie far apart.
    cluster_voxel_m
        Clusters are linked between the occupied cells of a grid this fine (metres), so the
        cost does not grow with the density of the cloud; well below ``link_radius_m``.
    min_object_points
        The largest cluster must have at least this many points to be the object.
    """

    plane_distance_m: float = 0.005
    ransac_iterations: int = 1000
    ransac_score_points: int = 5000
    min_plane_fraction: float = 0.2
    min_viewpoint_side_fraction: float = 0.0
    max_scene_extent_m: float = 20.0
    min_height_m: float = 0.008
    max_height_m: float = 0.5
    link_radius_m: float = 0.015
    cluster_voxel_m: float = 0.004
    min_object_points: int = 100

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_height_m < self.max_height_m:
            raise InputError(f"expected 0 <= min_height_m < max_height_m, got {self.min_height_m} and "
                             f"{self.max_height_m}")
        if not 0 < self.cluster_voxel_m < self.link_radius_m:
            raise InputError(f"expected 0 < cluster_voxel_m < link_radius_m, got {self.cluster_voxel_m} and "
                             f"{self.link_radius_m}")
        if self.min_object_points < 1:
            raise InputError(f"expected min_object_points >= 1, got {self.min_object_points}")

    def preprocess_options(self) -> PreprocessOptions:
        """The pre-processing that finds the table: plane search only, metres, every point kept."""
        return PreprocessOptions(
            units="m", max_extent_m=self.max_scene_extent_m, plane_distance_m=self.plane_distance_m,
            ransac_iterations=self.ransac_iterations, ransac_score_points=self.ransac_score_points,
            min_plane_fraction=self.min_plane_fraction, min_viewpoint_side_fraction=self.min_viewpoint_side_fraction,
            remove_outliers=False, max_points=None, require_volume=False)


@dataclass(frozen=True)
class GraspEvaluationOptions:
    """Thresholds of :func:`evaluate_cornell`: the metrics' (and the camera fit's), the
    segmentation's, and the seed of every image's random choices."""

    metric: CornellMetricOptions = DEFAULT_OPTIONS
    segmentation: SegmentationOptions = field(default_factory=SegmentationOptions)
    seed: int = 0


@dataclass(frozen=True, eq=False)
class ObjectSegment:
    """The object :func:`segment_object` found.

    Attributes
    ----------
    indices
        (k,) int64, ascending: rows of the input points that are the object.
    support_plane
        The table, normal towards the camera, metres.
    n_candidates
        Points between the height limits above the table.
    n_clusters
        Clusters among them; the largest is the object.
    """

    indices: NDArray[np.int64]
    support_plane: SupportPlane
    n_candidates: int
    n_clusters: int

    def __post_init__(self) -> None:
        self.indices.setflags(write=False)


def segment_object(points_m: ArrayLike, *, viewpoint_m: ArrayLike,
                   options: SegmentationOptions = SegmentationOptions(),
                   rng: np.random.Generator) -> ObjectSegment:
    """The object standing on the table of a scene, by geometry alone.

    Parameters
    ----------
    points_m
        (n, 3) float, metres, any frame: the whole scene (NaN rows are never the object).
    viewpoint_m
        (3,) the camera centre in the same frame: which side of the table is up.
    options
        Thresholds, see :class:`SegmentationOptions`.
    rng
        RANSAC's randomness.

    Raises
    ------
    DegenerateCloudError
        No support plane is found, or no cluster of ``min_object_points`` stands on it.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    points = np.asarray(points_m, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"expected points as an (n, 3) array, got shape {points.shape}")
    finite = np.all(np.isfinite(points), axis=1)
    try:
        found = preprocess(points[finite], viewpoint=viewpoint_m, options=options.preprocess_options(), rng=rng)
    except DegenerateCloudError as exc:  # e.g. nothing left once the table is gone
        raise DegenerateCloudError(f"expected an object standing on a table, got none: {exc}") from None
    plane = found.support_plane
    if plane is None:
        detail = next(s.detail for s in found.steps if s.name == "support_plane")
        raise DegenerateCloudError(f"expected a table under the object, got {detail}")
    height = plane.signed_distance(points)
    candidates = np.flatnonzero(finite & (height >= options.min_height_m) & (height <= options.max_height_m))
    if len(candidates) < options.min_object_points:
        raise DegenerateCloudError(
            f"expected at least {options.min_object_points} points {1e3 * options.min_height_m:g}-"
            f"{1e3 * options.max_height_m:g} mm above the table, got {len(candidates)}")
    cells, cell_of = np.unique(np.floor(points[candidates] / options.cluster_voxel_m).astype(np.int64), axis=0,
                               return_inverse=True)
    centres = (cells + 0.5) * options.cluster_voxel_m
    pairs = close_pairs(centres, options.link_radius_m)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(cells),) * 2)
    n_clusters, cell_labels = connected_components(graph, directed=False)
    labels = cell_labels[cell_of.ravel()]
    sizes = np.bincount(labels, minlength=n_clusters)
    largest = int(np.argmax(sizes))
    if sizes[largest] < options.min_object_points:
        raise DegenerateCloudError(
            f"expected a cluster of at least {options.min_object_points} points on the table, got "
            f"{n_clusters} clusters of at most {sizes[largest]}")
    logger.debug("object: %d of %d points above the table, %d clusters", sizes[largest], len(candidates),
                 n_clusters)
    return ObjectSegment(candidates[labels == largest], plane, len(candidates), int(n_clusters))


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
