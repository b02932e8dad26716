"""One object through a sequence of frames: each frame starts from the previous frame's result.

A camera on a robot sees the same object for many frames in a row. :class:`Tracker` keeps
what the last frame found and, on the next cloud:

* **fit**: if the previous model (moved by the shift of the cloud's centroid) still explains
  most of the pre-processed points, it is the only start of a short refinement
  (``FitOptions.warm_points``, ``warm_rounds``, ``warm_iterations``); otherwise, or if the
  refined model's residual or inlier share jumps (another object, a big move), the frame is
  solved from nothing as :meth:`Pipeline.predict` would.
* **candidates, cues and regions**: found on a *reference* model, they are carried to each
  later frame in the object's frame, i.e. moved by the rigid motion that takes the reference
  model onto the current one. They are found again once the model's shape has changed, or it
  has turned or moved, beyond the tolerances of :class:`TrackOptions` since the reference
  (the side the camera sees, and so the observed points among the candidates, has changed),
  or after ``TrackOptions.max_carried_frames`` frames.
* **support plane**: the last frame's plane is followed to this cloud (a few robustly
  weighted least-squares steps from it, then the inlier, turn and side tests of
  :class:`TrackOptions`) instead of a RANSAC search; the search runs when it does not hold (the
  camera or the table moved too much, the table left the view), and on the first frame.
  The pre-processing report's plane step says which.
* **image features**: while the crop barely changes (same size, nearly the same pixels), the
  backbone's output for the previous crop is used again.

Each result says which path it took (:class:`~affordgrasp.pipeline.result.TrackingInfo`); its
JSON is the one :meth:`Pipeline.predict` writes, with ``tracking`` filled in.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Sequence
from concurrent.futures import Future
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from affordgrasp.errors import FitError, InputError
from affordgrasp.geometry._residuals import distances, grid_points
from affordgrasp.geometry._states import States
from affordgrasp.geometry.cues import CloudCues
from affordgrasp.geometry.fitting import FitOptions, SuperquadricFit, fit_superquadric
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.geometry.scoring import ConstrainedGrasps, RankedRegion
from affordgrasp.geometry.superquadric import Superquadric
from affordgrasp.geometry.triangulation import GraspCandidates, grasp_candidates
from affordgrasp.perception.backbone import Backbone, BackboneOutput
from affordgrasp.perception.perceiver import AttributePerceiver
from affordgrasp.pipeline.core import Pipeline, feature_pool, prepare_cloud
from affordgrasp.pipeline.result import PredictionResult, TrackingInfo
from affordgrasp.preprocess.options import PreprocessOptions
from affordgrasp.preprocess.follow import follow_plane, plane_share
from affordgrasp.preprocess.plane import find_support_plane

__all__ = ["TrackOptions", "Tracker"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrackOptions:
    """Tolerances of :class:`Tracker`; lengths in metres, angles in radians.

    Attributes
    ----------
    min_overlap
        Share of the new cloud's points that must lie within ``overlap_distance_m`` (or
        ``inlier_sigmas`` times the previous residual, if larger) of the previous model, moved
        by the centroid's shift, for a warm start; below it the cloud shows something else.
    overlap_distance_m
        See ``min_overlap``.
    inlier_sigmas
        See ``min_overlap``.
    max_residual_ratio, residual_slack_m
        A warm fit whose residual exceeds ``max_residual_ratio`` times the previous one plus
        ``residual_slack_m`` is dropped for a cold fit.
    max_inlier_drop
        Likewise for a warm fit whose inlier share falls by more than this below the previous.
    max_jump_m
        A centroid that moves farther than this between frames is another object or a big
        move: cold fit.
    max_surface_change_m
        Candidates, cues and regions are found again once the model's shape has changed since
        they were found: the RMS radial distance, in the object's frame, from the reference
        model's surface samples to the current model's surface exceeds this (the candidates'
        spacing is 3 mm: below it the carried candidates stay within one spacing of the
        surface; warm refits of a box's unseen side jitter by 1-2 mm from frame to frame).
    max_view_change_rad
        Likewise once the direction from the object's centre to the camera has turned by more
        than this angle (the seen side, and so the observed candidates, changes).
    max_carried_frames
        Likewise after this many frames, whatever the motion.
    image_tolerance, image_size_change
        The crop's features are reused while its width and height differ by at most
        ``image_size_change`` (a fraction) from those of the crop they were computed on, and
        its mean absolute pixel difference from that crop, on 32 x 32 thumbnails, is at most
        ``image_tolerance`` of the full range.
    plane_search_m
        The last frame's support plane is followed from the points within this distance of
        it: a camera that turns 2 degrees moves a table seen at 0.6-1 m by 2-3.5 cm, far
        beyond the plane's band, but seldom this far off near the object.
    max_plane_turn_rad
        The followed plane holds only if its normal turned by at most this angle from the last
        frame's (the camera turns a few degrees a frame at most).
    max_plane_share_drop
        ... and if the share of the points it holds fell by at most this fraction of the last
        frame's share; otherwise the table no longer fills the view as it did, and RANSAC
        searches again.
    """

    min_overlap: float = 0.6
    overlap_distance_m: float = 0.01
    inlier_sigmas: float = 3.0
    max_residual_ratio: float = 1.5
    residual_slack_m: float = 0.001
    max_inlier_drop: float = 0.1
    max_jump_m: float = 0.05
    max_surface_change_m: float = 0.003
    max_view_change_rad: float = math.radians(10.0)
    max_carried_frames: int = 30
    image_tolerance: float = 0.05
    image_size_change: float = 0.05
    plane_search_m: float = 0.03
    max_plane_turn_rad: float = math.radians(5.0)
    max_plane_share_drop: float = 0.2

    def __post_init__(self) -> None:
        for name in ("min_overlap", "max_inlier_drop", "image_tolerance", "image_size_change", "max_plane_share_drop"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise InputError(f"expected {name} in [0, 1], got {value!r}")
        for name in ("overlap_distance_m", "inlier_sigmas", "max_residual_ratio", "max_jump_m", "max_surface_change_m",
                     "max_view_change_rad", "plane_search_m", "max_plane_turn_rad"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                raise InputError(f"expected {name} > 0, got {value!r}")
        if not self.residual_slack_m >= 0:
            raise InputError(f"expected residual_slack_m >= 0, got {self.residual_slack_m!r}")
        if not (isinstance(self.max_carried_frames, int) and self.max_carried_frames >= 1):
            raise InputError(f"expected max_carried_frames as an integer >= 1, got {self.max_carried_frames!r}")


class _ReusedFeatures:
    """A backbone that answers a single crop close to the last one with the last output, and
    can start on a crop in a thread before it is asked (:meth:`prefetch`)."""

    def __init__(self, backbone: Backbone, tolerance: float, size_change: float) -> None:
        self.backbone, self.tolerance, self.size_change = backbone, tolerance, size_change
        self.name, self.feature_dim = backbone.name, backbone.feature_dim
        self.has_imagenet_head = backbone.has_imagenet_head
        self._last: tuple[tuple[int, ...], NDArray[np.float32], BackboneOutput] | None = None
        self._pending: tuple[NDArray[np.uint8], Future[BackboneOutput]] | None = None
        self.reused = False

    def _close(self, image: NDArray[np.uint8]) -> tuple[bool, NDArray[np.float32]]:
        thumb = _thumbnail(image)
        last = self._last
        close = (last is not None and image.ndim == 3 and last[0][2:] == image.shape[2:]
                 and all(abs(a / b - 1.0) <= self.size_change for a, b in zip(image.shape[:2], last[0][:2]))
                 and float(np.mean(np.abs(thumb - last[1]))) <= self.tolerance)
        return close, thumb

    def prefetch(self, image: NDArray[np.uint8]) -> None:
        """Start the backbone on ``image`` in a thread unless the last output will do."""
        self._pending = None
        image = np.asarray(image)
        if not self._close(image)[0]:
            self._pending = (image, feature_pool().submit(self.backbone, [image]))

    def __call__(self, images: Sequence[NDArray[np.uint8]]) -> BackboneOutput:
        if len(images) != 1:  # scene tiles: not cached
            return self.backbone(images)
        image = np.asarray(images[0])
        close, thumb = self._close(image)
        if close:
            self.reused = True
            return self._last[2]
        pending, self._pending = self._pending, None
        output = pending[1].result() if pending is not None and pending[0] is images[0] else self.backbone(images)
        self._last = (image.shape, thumb, output)  # the reference stays the crop the output is of
        return output

    def clear(self) -> None:
        self._last = self._pending = None


def _thumbnail(image: NDArray[np.uint8], size: int = 32) -> NDArray[np.float32]:
    """(size, size, c) float in [0, 1]: block means of the image (nearest rows and columns)."""
    if image.ndim != 3 or image.shape[0] == 0 or image.shape[1] == 0:
        return np.zeros((size, size, 1), dtype=np.float32)
    rows = np.linspace(0, image.shape[0] - 1, size).astype(np.int64)
    cols = np.linspace(0, image.shape[1] - 1, size).astype(np.int64)
    return image[rows][:, cols].astype(np.float32) / 255.0


@dataclass(frozen=True, eq=False)
class _Reference:
    """What later frames carry: the model the candidates, cues and grasps were found on."""

    model: Superquadric
    view_obj: NDArray[np.float64] | None  # unit direction to the camera, cloud frame
    candidates: GraspCandidates
    cues: CloudCues | None
    grasps: ConstrainedGrasps
    frame: int


class Tracker:
    """Predictions for a sequence of clouds of one object at a time, each frame starting from the
    previous one's result (see the module docstring).

    Parameters
    ----------
    pipeline
        The :class:`~affordgrasp.pipeline.core.Pipeline` whose stages run.
    options
        A :class:`TrackOptions`.
    seed
        Seed of the random generator the frames draw their subsamples from, unless
        :meth:`update` is given one: a sequence gives the same results for the same seed.
    """

    def __init__(self, pipeline: Pipeline, *, options: TrackOptions = TrackOptions(), seed: int = 0) -> None:
        if not isinstance(pipeline, Pipeline):
            raise InputError(f"expected a Pipeline, got {type(pipeline).__name__}")
        if not isinstance(options, TrackOptions):
            raise InputError(f"expected TrackOptions, got {type(options).__name__}")
        self.pipeline = pipeline
        self.options = options
        self.seed = seed
        self._features = _ReusedFeatures(pipeline.backbone, options.image_tolerance, options.image_size_change) \
            if pipeline.backbone is not None else None
        base = pipeline.perceiver
        self._perceiver = base if self._features is None else AttributePerceiver(
            base.schema, model=base.model, backbone=self._features, options=base.options)
        self.reset()

    def reset(self) -> None:
        """Forget the sequence: the next frame is solved from nothing."""
        self.frames_ = 0
        self.last_: PredictionResult | None = None
        self._centroid: NDArray[np.float64] | None = None
        self._reference: _Reference | None = None
        self._plane: tuple[SupportPlane, float] | None = None  # the last plane found, its share of the points
        self._rng = np.random.default_rng(self.seed)
        if self._features is not None:
            self._features.clear()

    def update(self, points: ArrayLike, *, colors_rgb: ArrayLike | None = None, image: NDArray[np.uint8] | None = None,
               scene: NDArray[np.uint8] | None = None, room: str | None = None, viewpoint: ArrayLike | None = None,
               complete: bool = False, support_plane: SupportPlane | None = None, up: ArrayLike | None = None,
               frame_id: str = "cloud", name: str = "", rng: np.random.Generator | None = None) -> PredictionResult:
        """The next frame's result; arguments as for :meth:`Pipeline.predict`. The clouds of one
        sequence must share a frame that moves with the camera (or stays put)."""
        pipeline = self.pipeline
        rng = self._rng if rng is None else rng
        start = time.perf_counter()
        pipeline.perceiver.check_inputs(image=image, scene=scene, room=room)
        if self._features is not None and image is not None and pipeline.options.concurrent_features:
            self._features.prefetch(image)  # beside the pre-processing and the fit
        prepared = prepare_cloud(points, colors_rgb=colors_rgb, viewpoint=viewpoint, complete=complete,
                                 support_plane=support_plane, preprocess_options=pipeline.options.preprocess,
                                 fit_options=pipeline.options.fit, rng=rng, plane_search=self._search_plane)
        centroid = prepared.points_m.mean(axis=0)
        model, path, reason = self._fit(prepared.points_m, centroid, prepared.viewpoint_m, prepared.support_plane, rng)
        fitted = prepared.with_fit(model)
        timings = dict(fitted.timings_s)

        reference = self._reference
        view_obj = _view_direction(model, prepared.viewpoint_m)
        stale = path == "cold" or reference is None or self._stale(reference, model, view_obj)
        reused: list[str] = []
        clock = time.perf_counter()
        if stale:
            candidates = grasp_candidates(model, fitted.points_m, options=pipeline.options.candidates)
            timings["candidates"] = time.perf_counter() - clock
            clock = time.perf_counter()
            cues = pipeline._measure(fitted, up)
            timings["cues"] = time.perf_counter() - clock
            carried = None
        else:
            rotation, translation = _motion(reference.model, model)
            candidates = _moved_candidates(reference.candidates, rotation, translation)
            timings["candidates"] = time.perf_counter() - clock
            clock = time.perf_counter()
            cues = None if reference.cues is None else _moved_cues(reference.cues, rotation)
            timings["cues"] = time.perf_counter() - clock
            reused += ["candidates", "cues"]

            def carried(contain: bool) -> ConstrainedGrasps | None:
                if reference.grasps.contain != contain:
                    return None  # the affordances changed their mind: the constraint changes
                reused.append("regions")
                return _moved_grasps(reference.grasps, rotation, translation, frame_id)

        if self._features is not None:
            self._features.reused = False
        info = TrackingInfo(self.frames_, path, reason)
        result = pipeline._conclude(fitted, candidates, timings, start, image=image, scene=scene, room=room, up=up,
                                    frame_id=frame_id, name=name, cues=cues, perceiver=self._perceiver,
                                    carried=carried)
        if self._features is not None and self._features.reused and image is not None:
            reused.append("features")
        result = dataclasses.replace(result, tracking=dataclasses.replace(info, reused=tuple(reused)))
        if stale:
            self._reference = _Reference(model, view_obj, candidates, cues, result.grasps, self.frames_)
        elif "regions" not in reused:  # new grasps on the carried candidates: they age as the candidates do
            self._reference = _Reference(model, reference.view_obj, candidates, cues, result.grasps, reference.frame)
        self.last_, self._centroid = result, centroid  # only a frame that went through counts
        self.frames_ += 1
        return result

    def _search_plane(self, points_m: NDArray[np.float64], viewpoint_m: NDArray[np.float64],
                      options: PreprocessOptions, rng: np.random.Generator) -> tuple[SupportPlane | None, str]:
        """The pre-processing's plane step: the last frame's plane followed, or else RANSAC."""
        why = ""
        if self._plane is not None:
            plane, detail = follow_plane(points_m, viewpoint_m, *self._plane, options,
                                         search_m=self.options.plane_search_m,
                                         max_turn_rad=self.options.max_plane_turn_rad,
                                         max_share_drop=self.options.max_plane_share_drop)
            if plane is not None:
                self._plane = (plane, plane_share(points_m, plane, options))
                return plane, detail
            why = f" (the previous frame's plane did not hold: {detail})"
        plane, detail = find_support_plane(points_m, viewpoint_m, options, rng)
        self._plane = None if plane is None else (plane, plane_share(points_m, plane, options))
        return plane, detail + why

    def _fit(self, points_m: NDArray[np.float64], centroid: NDArray[np.float64],
             viewpoint_m: NDArray[np.float64] | None, plane: SupportPlane | None,
             rng: np.random.Generator) -> tuple[SuperquadricFit, str, str]:
        """This frame's model, the path that found it and why."""
        fit_options = self.pipeline.options.fit or FitOptions()
        last = self.last_
        if last is None or self._centroid is None:
            return self._cold(points_m, viewpoint_m, plane, fit_options, rng), "cold", "first frame"
        opts = self.options
        previous = last.fitted.superquadric
        shift = centroid - self._centroid
        if float(np.linalg.norm(shift)) > opts.max_jump_m:
            return (self._cold(points_m, viewpoint_m, plane, fit_options, rng), "cold",
                    f"the cloud's centre jumped {float(np.linalg.norm(shift)):.3f} m")
        start_model = Superquadric(previous.scale, previous.exponents, previous.rotation, previous.translation + shift)
        sample = points_m[rng.choice(points_m.shape[0], size=min(points_m.shape[0], 256), replace=False)]
        near = max(opts.overlap_distance_m, opts.inlier_sigmas * previous.residual_m)
        overlap = float(np.mean(np.abs(distances(_states(start_model), sample)[0]) <= near))
        if overlap < opts.min_overlap:
            return (self._cold(points_m, viewpoint_m, plane, fit_options, rng), "cold",
                    f"the previous model explains {overlap:.0%} of the points")
        try:
            warm = fit_superquadric(points_m, viewpoint_m, plane, options=fit_options, rng=rng,
                                    warm_start=start_model)
        except FitError as exc:
            return self._cold(points_m, viewpoint_m, plane, fit_options, rng), "cold", f"the warm fit failed: {exc}"
        limit = opts.max_residual_ratio * previous.residual_m + opts.residual_slack_m
        inlier_share, previous_share = float(warm.inliers.mean()), float(previous.inliers.mean())
        if warm.residual_m > limit:
            return (self._cold(points_m, viewpoint_m, plane, fit_options, rng), "cold",
                    f"the warm fit's residual jumped to {warm.residual_m:.4f} m (limit {limit:.4f})")
        if inlier_share < previous_share - opts.max_inlier_drop:
            return (self._cold(points_m, viewpoint_m, plane, fit_options, rng), "cold",
                    f"the warm fit's inlier share fell to {inlier_share:.0%} from {previous_share:.0%}")
        return warm, "warm", f"the previous model explains {overlap:.0%} of the points"

    @staticmethod
    def _cold(points_m: NDArray[np.float64], viewpoint_m: NDArray[np.float64] | None, plane: SupportPlane | None,
              fit_options: FitOptions, rng: np.random.Generator) -> SuperquadricFit:
        return fit_superquadric(points_m, viewpoint_m, plane, options=fit_options, rng=rng)

    def _stale(self, reference: _Reference, model: Superquadric, view_obj: NDArray[np.float64] | None) -> bool:
        """Whether the carried stages must be found again on ``model``."""
        opts = self.options
        old = reference.model
        turn = 0.0
        if view_obj is not None and reference.view_obj is not None:
            turn = math.acos(float(np.clip(view_obj @ reference.view_obj, -1.0, 1.0)))
        reasons = [
            why for why, found in (
                ("age", self.frames_ - reference.frame >= opts.max_carried_frames),
                ("shape", _surface_change_m(old, model) > opts.max_surface_change_m),
                ("view", turn > opts.max_view_change_rad or (view_obj is None) != (reference.view_obj is None)),
            ) if found]
        if reasons:
            logger.debug("frame %d: candidates, cues and regions found again (%s)", self.frames_, ", ".join(reasons))
        return bool(reasons)


def _surface_change_m(old: Superquadric, new: Superquadric) -> float:
    """RMS radial distance, metres, from ``old``'s surface samples to ``new``'s surface, both in
    their own object frames (the shape's change, whatever the pose's)."""
    shape = lambda m: States(np.asarray(m.scale, dtype=np.float64)[None].copy(),  # noqa: E731
                             np.asarray(m.exponents, dtype=np.float64)[None].copy(), np.zeros((1, 3)), np.eye(3)[None])
    samples = grid_points(shape(old))[0][0]
    return float(np.sqrt(np.mean(distances(shape(new), samples)[0] ** 2)))


def _view_direction(model: Superquadric, viewpoint_m: NDArray[np.float64] | None) -> NDArray[np.float64] | None:
    """(3,) unit vector from the model's centre to the camera, cloud frame (None without a camera).

    Not in the model's frame: about the axis of a round model the fit's rotation is free, and
    would turn that frame from one frame to the next while the camera stays put. In the cloud
    frame a camera turning about its own centre turns it too, which refreshes early, never late.
    """
    if viewpoint_m is None:
        return None
    towards = viewpoint_m - model.translation
    norm = float(np.linalg.norm(towards))
    return towards / norm if norm > 0 else None


def _states(model: Superquadric) -> States:
    return States(np.asarray(model.scale, dtype=np.float64)[None].copy(),
                  np.asarray(model.exponents, dtype=np.float64)[None].copy(),
                  np.asarray(model.translation, dtype=np.float64)[None].copy(),
                  np.asarray(model.rotation, dtype=np.float64)[None].copy())


def _motion(old: Superquadric, new: Superquadric) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(R, t)`` with ``x_new = R x_old + t``: the rigid motion taking ``old``'s object frame onto ``new``'s."""
    rotation = new.rotation @ old.rotation.T
    return rotation, new.translation - rotation @ old.translation


def _moved(points: NDArray[np.float64], rotation: NDArray[np.float64], translation: NDArray[np.float64]) -> NDArray[np.float64]:
    return points @ rotation.T + translation


def _moved_candidates(candidates: GraspCandidates, rotation: NDArray[np.float64],
                      translation: NDArray[np.float64]) -> GraspCandidates:
    # Distances between candidates do not change, so neither do their triangles and close pairs.
    moved = GraspCandidates(_moved(candidates.points_m, rotation, translation), candidates.from_model,
                            candidates.triangles, candidates.diameter_threshold_m)
    moved._pairs.update(candidates._pairs)
    return moved


def _moved_cues(cues: CloudCues, rotation: NDArray[np.float64]) -> CloudCues:
    return dataclasses.replace(cues, vertical=rotation @ cues.vertical)


def _moved_grasps(grasps: ConstrainedGrasps, rotation: NDArray[np.float64], translation: NDArray[np.float64],
                  frame_id: str) -> ConstrainedGrasps:
    items = grasps.before + grasps.after
    if not items:
        return dataclasses.replace(grasps, vertical=rotation @ grasps.vertical)
    hands = rotation @ np.array([item.pose.rotation for item in items])
    quaternions = Rotation.from_matrix(hands).as_quat()  # one call: scipy's cost is per call

    def ranked(k: int, item: RankedRegion) -> RankedRegion:
        region, pose = item.region, item.pose
        region = dataclasses.replace(region, centroid_m=rotation @ region.centroid_m + translation,
                                     anchor_m=rotation @ region.anchor_m + translation)
        pose = dataclasses.replace(
            pose, position_m=rotation @ pose.position_m + translation, rotation=hands[k],
            quaternion_xyzw=quaternions[k], frame_id=frame_id,
            approach=rotation @ pose.approach, closing_axis=rotation @ pose.closing_axis,
            grasp_point_m=rotation @ pose.grasp_point_m + translation)
        return dataclasses.replace(item, region=region, pose=pose)

    moved = [ranked(k, item) for k, item in enumerate(items)]
    n_before = len(grasps.before)
    return dataclasses.replace(grasps, before=tuple(moved[:n_before]), after=tuple(moved[n_before:]),
                               vertical=rotation @ grasps.vertical)
