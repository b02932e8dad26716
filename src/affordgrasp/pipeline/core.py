"""The stages end to end (thesis figure 5.1).

``fit_cloud``: pre-process one object's cloud and fit its superquadric.
``plan_grasps``: then grasp candidates (surface samples + observed points, Delaunay), dense grasp
regions, and a 6-D hand pose per region, best first (geometry only, thesis chapter 3).
``Pipeline``: attributes, affordances and affordance-constrained grasps
(:func:`~affordgrasp.geometry.scoring.constrained_grasps`, thesis 5.1) for one observation.

The cloud's frame is kept throughout: poses come out in it, named by ``frame_id``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from affordgrasp.geometry.cues import CloudCues, CueOptions, cloud_cues
from affordgrasp.geometry.fitting import FitOptions, SuperquadricFit, fit_superquadric
from affordgrasp.geometry.hand import HandProfile, load_hand
from affordgrasp.geometry.poses import GraspPose, PoseOptions, hand_poses
from affordgrasp.geometry.regions import GraspRegion, RegionOptions, find_regions
from affordgrasp.geometry.scoring import ConstrainedGrasps, ScoringOptions, constrained_grasps
from affordgrasp.geometry.slabs import SlabOptions
from affordgrasp.geometry.triangulation import CandidateOptions, GraspCandidates, grasp_candidates
from affordgrasp.errors import DegenerateCloudError, InputError
from affordgrasp._checks import check_cloud
from affordgrasp.geometry.plane import SupportPlane
from affordgrasp.preprocess import Preprocessed, PreprocessOptions, preprocess
from affordgrasp.preprocess.clean import PlaneSearch
from affordgrasp.knowledge.kb import KnowledgeBase
from affordgrasp.perception.backbone import Backbone, BackboneOutput
from affordgrasp.perception.perceiver import AttributePerceiver, PerceptionOptions
from affordgrasp.pipeline.result import PredictionResult, TrackingInfo

if TYPE_CHECKING:  # the heads import scikit-learn, which costs a second at start-up
    from affordgrasp.perception.heads import AttributeModel
    from affordgrasp.pipeline.ranking import GraspRanker
    from affordgrasp.pipeline.tracking import TrackOptions, Tracker

__all__ = ["FittedCloud", "GraspPlan", "Pipeline", "PipelineOptions", "PreparedCloud", "fit_cloud", "plan_grasps",
           "prepare_cloud"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class FittedCloud:
    """A pre-processed cloud and its superquadric.

    Attributes
    ----------
    points_m
        (n, 3) float, metres, cloud frame: the points the model was fitted to.
    preprocessed
        The pre-processing report, or None when it was skipped.
    superquadric
        The fitted model, cloud frame.
    viewpoint_m
        (3,) camera centre used for the fit, or None for a complete cloud.
    support_plane
        The plane the object rests on (given, or found by pre-processing), or None.
    timings_s
        Wall time per stage, seconds.
    """

    points_m: NDArray[np.float64]
    preprocessed: Preprocessed | None
    superquadric: SuperquadricFit
    viewpoint_m: NDArray[np.float64] | None
    support_plane: SupportPlane | None = None
    timings_s: Mapping[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON view: lengths in metres, angles in radians, quaternions x y z w."""
        sq = self.superquadric
        prepared = self.preprocessed
        plane = self.support_plane
        return {
            "points": int(self.points_m.shape[0]),
            "preprocessing": None
            if prepared is None
            else [
                {"step": s.name, "points_in": s.points_in, "points_out": s.points_out, "detail": s.detail}
                for s in prepared.steps
            ],
            "support_plane": None if plane is None else {"normal": plane.normal.tolist(), "offset_m": plane.offset_m},
            "viewpoint_m": None if self.viewpoint_m is None else self.viewpoint_m.tolist(),
            "superquadric": {
                "scale_m": sq.scale.tolist(),
                "exponents": sq.exponents.tolist(),
                "translation_m": sq.translation.tolist(),
                "rotation": sq.rotation.tolist(),
                "euler_zyx_rad": sq.euler_zyx.tolist(),
                "quaternion_xyzw": sq.quaternion_xyzw.tolist(),
                "volume_m3": sq.volume,
            },
            "fit": {
                "residual_m": sq.residual_m,
                "cost": sq.cost,
                "iterations": sq.iterations,
                "inlier_fraction": float(sq.inliers.mean()),
                "time_s": sq.time_s,
            },
            "timings_s": dict(self.timings_s),
        }


@dataclass(frozen=True, eq=False)
class GraspPlan:
    """Grasp regions on a fitted object, best first, each with its hand pose.

    ``regions[i]`` is reached with ``poses[i]``; ``timings_s`` includes the fit's stages.
    """

    fitted: FittedCloud
    candidates: GraspCandidates
    regions: tuple[GraspRegion, ...]
    poses: tuple[GraspPose, ...]
    hand: HandProfile
    timings_s: Mapping[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """:meth:`FittedCloud.to_dict` plus the hand, the candidates and the ranked regions."""
        payload = self.fitted.to_dict()
        payload["timings_s"] = dict(self.timings_s)
        payload["hand"] = self.hand.name
        payload["candidates"] = int(self.candidates.points_m.shape[0])
        payload["regions"] = [
            {
                "rank": rank,
                "centroid_m": region.centroid_m.tolist(),
                "n_points": region.n_points,
                "mean_density": region.mean_density,
                "score": region.score,
                "pose": pose.to_dict(),
            }
            for rank, (region, pose) in enumerate(zip(self.regions, self.poses, strict=True), start=1)
        ]
        return payload


def fit_cloud(
    points: ArrayLike,
    *,
    colors_rgb: ArrayLike | None = None,
    viewpoint: ArrayLike | None = None,
    complete: bool = False,
    support_plane: SupportPlane | None = None,
    preprocess_options: PreprocessOptions | None = PreprocessOptions(),
    fit_options: FitOptions | None = None,
    rng: np.random.Generator,
) -> FittedCloud:
    """Pre-process (unless ``preprocess_options`` is None) and fit a superquadric.

    ``points`` (n, 3) float in the unit ``preprocess_options.units`` says (metres when
    pre-processing is skipped). ``viewpoint`` is the camera centre in the same frame and unit
    (default the origin: a cloud in its sensor's frame); ``complete`` says the cloud covers
    the whole object (fused views, a scan), so no side of it is unseen. The support plane
    (given in metres, or else found by pre-processing) constrains the fit.
    """
    prepared = prepare_cloud(points, colors_rgb=colors_rgb, viewpoint=viewpoint, complete=complete,
                             support_plane=support_plane, preprocess_options=preprocess_options,
                             fit_options=fit_options, rng=rng)
    model = fit_superquadric(prepared.points_m, viewpoint_m=prepared.viewpoint_m, support_plane=prepared.support_plane,
                             options=fit_options, rng=rng)
    return prepared.with_fit(model)


@dataclass(frozen=True, eq=False)
class PreparedCloud:
    """A cloud ready to fit: the points (metres), the camera centre (None for a complete
    cloud), the support plane and the pre-processing report (None when skipped)."""

    points_m: NDArray[np.float64]
    preprocessed: Preprocessed | None
    viewpoint_m: NDArray[np.float64] | None
    support_plane: SupportPlane | None
    preprocess_s: float

    def with_fit(self, model: SuperquadricFit) -> FittedCloud:
        """The :class:`FittedCloud` of this cloud and its ``model``."""
        timings = MappingProxyType({"preprocess": self.preprocess_s, "fit": model.time_s})
        return FittedCloud(self.points_m, self.preprocessed, model, self.viewpoint_m, self.support_plane, timings)


def prepare_cloud(
    points: ArrayLike,
    *,
    colors_rgb: ArrayLike | None = None,
    viewpoint: ArrayLike | None = None,
    complete: bool = False,
    support_plane: SupportPlane | None = None,
    preprocess_options: PreprocessOptions | None = PreprocessOptions(),
    fit_options: FitOptions | None = None,
    rng: np.random.Generator,
    plane_search: PlaneSearch | None = None,
) -> PreparedCloud:
    """The pre-processing half of :func:`fit_cloud` (arguments as there; ``plane_search`` as
    for :func:`~affordgrasp.preprocess.clean.preprocess`)."""
    start = time.perf_counter()
    if preprocess_options is None:
        prepared = None
        points_m = check_cloud(points, min_points=(fit_options or FitOptions()).min_points)
        viewpoint_m = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64)
    else:
        prepared = preprocess(
            points, colors_rgb=colors_rgb, viewpoint=viewpoint, support_plane=support_plane,
            options=preprocess_options, rng=rng, plane_search=plane_search,
        )
        points_m, viewpoint_m = prepared.points_m, prepared.viewpoint_m
        support_plane = prepared.support_plane
    return PreparedCloud(points_m, prepared, None if complete else viewpoint_m, support_plane,
                         time.perf_counter() - start)


def plan_grasps(
    points: ArrayLike,
    *,
    colors_rgb: ArrayLike | None = None,
    viewpoint: ArrayLike | None = None,
    complete: bool = False,
    support_plane: SupportPlane | None = None,
    hand: HandProfile | str = "icub",
    frame_id: str = "cloud",
    preprocess_options: PreprocessOptions | None = PreprocessOptions(),
    fit_options: FitOptions | None = None,
    candidate_options: CandidateOptions = CandidateOptions(),
    region_options: RegionOptions = RegionOptions(),
    pose_options: PoseOptions = PoseOptions(),
    rng: np.random.Generator,
) -> GraspPlan:
    """:func:`fit_cloud`, then grasp candidates, regions and hand poses (in ``frame_id``)."""
    profile = hand if isinstance(hand, HandProfile) else load_hand(hand)
    fitted = fit_cloud(
        points, colors_rgb=colors_rgb, viewpoint=viewpoint, complete=complete, support_plane=support_plane,
        preprocess_options=preprocess_options, fit_options=fit_options, rng=rng,
    )
    timings = dict(fitted.timings_s)
    start = time.perf_counter()
    candidates = grasp_candidates(fitted.superquadric, fitted.points_m, options=candidate_options)
    timings["candidates"] = time.perf_counter() - start
    start = time.perf_counter()
    regions = find_regions(candidates, options=region_options)
    timings["regions"] = time.perf_counter() - start
    start = time.perf_counter()
    poses = hand_poses(
        np.array([r.anchor_m for r in regions]).reshape(-1, 3),
        fitted.superquadric,
        profile,
        frame_id=frame_id,
        support_plane=fitted.support_plane,
        options=pose_options,
    )
    timings["poses"] = time.perf_counter() - start
    return GraspPlan(fitted, candidates, regions, poses, profile, MappingProxyType(timings))


# -- the whole pipeline (thesis figure 5.1) --------------------------------------------------------
def _pipeline_preprocess() -> PreprocessOptions:
    # A few thousand points describe one object for fitting and grasping; more only cost time,
    # so large clouds are thinned before the plane and outlier steps too.
    return PreprocessOptions(max_points=4000, presample_points=6000, ransac_score_points=2000)


def _pipeline_fit() -> FitOptions:
    # Stopping LM at a relative cost change of 1e-3 instead of 1e-5 left the median IoU and the
    # share above 0.8 unchanged on 100 single-view protocol clouds (with and without outliers)
    # and the median residual on the built-in views, and cut the fit on real views by 40 %.
    # A tracked frame's warm fit on 900 points instead of 400: on 60 rendered frames of the
    # built-in cereal box its shape moved 1.1 mm instead of 1.7 mm (RMS) from frame to frame, so
    # the carried candidates and grasps stayed valid on 98 % of the frames instead of 68 %. Its
    # rounds then stop after 3 LM iterations instead of 5: on 120 frames the same IoU with a
    # reference fit of each frame (median 0.964, as a cold fit's 0.966), 25 % less time.
    return FitOptions(relative_tolerance=1e-3, warm_points=900, warm_iterations=3)


@dataclass(frozen=True)
class PipelineOptions:
    """Settings of every stage; ``reasoner`` is the knowledge base's (``"bayes"`` or ``"tree"``),
    ``cues`` the measures of the pre-processed cloud (:mod:`affordgrasp.geometry.cues`).
    With ``concurrent_features`` the crop's image features are computed in a thread while the
    cloud is pre-processed and fitted (the backbone's runtime releases the GIL, so a second
    core runs it beside the fit)."""

    preprocess: PreprocessOptions = field(default_factory=_pipeline_preprocess)
    fit: FitOptions | None = field(default_factory=_pipeline_fit)
    candidates: CandidateOptions = field(default_factory=CandidateOptions)
    regions: RegionOptions = field(default_factory=RegionOptions)
    slabs: SlabOptions = field(default_factory=SlabOptions)
    poses: PoseOptions = field(default_factory=PoseOptions)
    scoring: ScoringOptions = field(default_factory=ScoringOptions)
    perception: PerceptionOptions = field(default_factory=PerceptionOptions)
    reasoner: str = "bayes"
    cues: CueOptions = field(default_factory=CueOptions)
    concurrent_features: bool = True


class Pipeline:
    """One observation in, one result out: pre-processing, superquadric, attributes, affordances,
    affordance-constrained grasp regions with hand poses.

    Parameters
    ----------
    kb : KnowledgeBase, optional
        A fitted knowledge base (e.g. :func:`~affordgrasp.knowledge.store.load_kb`). By default
        the one shipped in the package (:func:`~affordgrasp.knowledge.store.load_shipped_kb`),
        with the shipped heads unless ``model`` is given.
    model : AttributeModel, optional
        Trained attribute heads; without them only label-free sources and named rooms speak.
        Heads for another backbone or schema than the pipeline's raise
        :class:`~affordgrasp.errors.ModelMismatchError`. For the label-free sources alone, give
        a knowledge base and no model (e.g. ``Pipeline(builtin_knowledge_base())``).
    backbone : Backbone, optional
        Image features; by default an :class:`~affordgrasp.perception.backbone.EfficientNetLite0`,
        which loads its runtime graph on the first image.
    hand : HandProfile or str
        The end-effector (a profile or the name of a packaged one).
    options : PipelineOptions
    grasp_ranker : GraspRanker, optional
        A ranking learnt from executed grasps (:mod:`affordgrasp.pipeline.ranking`) that
        re-orders the first regions after the affordance constraint; without it they keep the
        thesis's order.
    """

    def __init__(self, kb: KnowledgeBase | None = None, *, model: AttributeModel | None = None,
                 backbone: Backbone | None = None, hand: HandProfile | str = "icub",
                 options: PipelineOptions = PipelineOptions(), grasp_ranker: GraspRanker | None = None) -> None:
        if kb is None:  # the shipped model: heads and the knowledge base learnt from what they say
            from affordgrasp.knowledge.store import load_shipped_kb
            from affordgrasp.perception.heads import load_shipped_model

            kb = load_shipped_kb()
            model = load_shipped_model() if model is None else model
        if not hasattr(kb, "tree_"):
            raise InputError("expected a fitted knowledge base, got one that was never fitted")
        kb.schema.check_labels("affordance", [options.scoring.contain_affordance])
        if backbone is None:
            from affordgrasp.perception.backbone import EfficientNetLite0

            backbone = EfficientNetLite0()  # the runtime graph loads on the first image
        if model is not None:
            model.check_compatible(backbone=backbone.name, schema=kb.schema)
        self.perceiver = AttributePerceiver(kb.schema, model=model, backbone=backbone, options=options.perception)
        self.kb = kb
        self.hand = hand if isinstance(hand, HandProfile) else load_hand(hand)
        self.options = options
        if grasp_ranker is not None and not hasattr(grasp_ranker, "coef_"):
            raise InputError("expected a fitted grasp ranker, got one that was never fitted")
        self.grasp_ranker = grasp_ranker

    @property
    def model(self) -> AttributeModel | None:
        """The attribute heads the perceiver uses, if any."""
        return self.perceiver.model

    @property
    def backbone(self) -> Backbone:
        """The backbone the perceiver looks at images with."""
        return self.perceiver.backbone

    def predict(self, points: ArrayLike, *, colors_rgb: ArrayLike | None = None, image: NDArray[np.uint8] | None = None,
                scene: NDArray[np.uint8] | None = None, room: str | None = None, viewpoint: ArrayLike | None = None,
                complete: bool = False, support_plane: SupportPlane | None = None, up: ArrayLike | None = None,
                frame_id: str = "cloud", name: str = "", rng: np.random.Generator | None = None) -> PredictionResult:
        """Run every stage on one object.

        ``points`` (n, 3) in the unit ``options.preprocess.units`` says, in the frame named
        ``frame_id`` (poses come out in it); ``image`` (h, w, 3) uint8 RGB crop of the object;
        ``scene`` a scene image or ``room`` a room name; ``viewpoint`` the camera centre (default
        the origin); ``up`` which way is up when no support plane is found.
        """
        rng = np.random.default_rng(0) if rng is None else rng
        start = time.perf_counter()
        self.perceiver.check_inputs(image=image, scene=scene, room=room)  # fail before any work
        perceiver = self._prefetching(image)
        fitted = fit_cloud(points, colors_rgb=colors_rgb, viewpoint=viewpoint, complete=complete,
                           support_plane=support_plane, preprocess_options=self.options.preprocess,
                           fit_options=self.options.fit, rng=rng)
        timings = dict(fitted.timings_s)
        clock = time.perf_counter()
        candidates = grasp_candidates(fitted.superquadric, fitted.points_m, options=self.options.candidates)
        timings["candidates"] = time.perf_counter() - clock
        clock = time.perf_counter()
        cues = self._measure(fitted, up)
        timings["cues"] = time.perf_counter() - clock
        return self._conclude(fitted, candidates, timings, start, image=image, scene=scene, room=room, up=up,
                              frame_id=frame_id, name=name, cues=cues, perceiver=perceiver)

    def _prefetching(self, image: NDArray[np.uint8] | None) -> AttributePerceiver | None:
        """A perceiver whose backbone output for ``image`` is already being computed in a thread
        (None when there is no crop, no backbone, or ``options.concurrent_features`` is off)."""
        backbone = self.perceiver.backbone
        if image is None or backbone is None or not self.options.concurrent_features:
            return None
        future = feature_pool().submit(backbone, [image])
        base = self.perceiver
        return AttributePerceiver(base.schema, model=base.model, backbone=_Prefetched(backbone, image, future),
                                  options=base.options)

    def tracker(self, *, options: TrackOptions | None = None, seed: int = 0) -> Tracker:
        """A :class:`~affordgrasp.pipeline.tracking.Tracker` running this pipeline over a sequence
        of frames, each starting from the previous frame's result."""
        from affordgrasp.pipeline.tracking import TrackOptions, Tracker

        return Tracker(self, options=TrackOptions() if options is None else options, seed=seed)

    def _measure(self, fitted: FittedCloud, up: ArrayLike | None) -> CloudCues | None:
        """The measures of the pre-processed cloud, or None (logged) when it has too few points."""
        try:
            return cloud_cues(fitted.points_m, fitted.superquadric, support_plane=fitted.support_plane,
                              viewpoint_m=fitted.viewpoint_m, up=up, options=self.options.cues)
        except DegenerateCloudError as exc:
            logger.warning("no cloud cues: %s", exc)
            return None

    def reconsider(self, result: PredictionResult, *, image: NDArray[np.uint8] | None = None,
                   scene: NDArray[np.uint8] | None = None, room: str | None = None,
                   name: str | None = None) -> PredictionResult:
        """Perception, reasoning and the affordance-constrained grasps again on ``result``'s fit
        and candidates, with other context (``image``, ``scene`` and ``room`` as for
        :meth:`predict`): what the pipeline concludes about the same observation elsewhere,
        without fitting again. The pre-processing, fit, candidate and cue timings are ``result``'s.
        """
        self.perceiver.check_inputs(image=image, scene=scene, room=room)
        timings = {stage: result.timings_s[stage] for stage in ("preprocess", "fit", "candidates", "cues")
                   if stage in result.timings_s}
        start = time.perf_counter() - sum(timings.values())
        # The vertical found before (from the support plane, or else the fit) stays the vertical,
        # and the cloud's measures stay the measures.
        return self._conclude(result.fitted, result.candidates, timings, start, image=image, scene=scene, room=room,
                              up=result.grasps.vertical, frame_id=result.frame_id,
                              name=result.name if name is None else name, cues=result.cues)

    def _conclude(self, fitted: FittedCloud, candidates: GraspCandidates, timings: dict[str, float], start: float, *,
                  image: NDArray[np.uint8] | None, scene: NDArray[np.uint8] | None, room: str | None,
                  up: ArrayLike | None, frame_id: str, name: str, cues: CloudCues | None = None,
                  perceiver: AttributePerceiver | None = None,
                  carried: Callable[[bool], ConstrainedGrasps | None] | None = None,
                  tracking: TrackingInfo | None = None) -> PredictionResult:
        """Perception, reasoning and constrained grasps on a fit (and the measures of its cloud,
        ``cues``); ``start`` is the run's clock start. ``perceiver`` stands in for the pipeline's;
        ``carried(contain)`` gives grasps found before for the same ``contain``, or None to find them."""
        clock = time.perf_counter()
        observation = (perceiver or self.perceiver).perceive(
            image=image, superquadric=fitted.superquadric, residual_m=fitted.superquadric.residual_m, scene=scene,
            room=room, name=name, cues=cues)
        timings["perception"] = time.perf_counter() - clock
        clock = time.perf_counter()
        prediction = self.kb.predict(observation, reasoner=self.options.reasoner)
        timings["reasoning"] = time.perf_counter() - clock
        clock = time.perf_counter()
        scoring = self.options.scoring
        contain = scoring.contain_affordance in prediction.holds
        grasps = None if carried is None else carried(contain)
        if grasps is None:
            # The hand must clear both the model's surface (the unseen side) and the observed cloud
            # (where the model falls short of the object): on 64 simulated views this cut the
            # approaches that collide from 62 % to 57 % of the top 5, at no cost in time.
            obstacles_m = np.concatenate([candidates.points_m, fitted.points_m])
            grasps = constrained_grasps(candidates, fitted.superquadric, self.hand, contain=contain,
                                        support_plane=fitted.support_plane, up=up, frame_id=frame_id,
                                        cloud_m=obstacles_m,
                                        region_options=self.options.regions, slab_options=self.options.slabs,
                                        pose_options=self.options.poses, scoring=scoring)
        if self.grasp_ranker is not None:  # idempotent, so grasps carried from a frame before may pass again
            grasps = self.grasp_ranker.rerank(grasps, superquadric=fitted.superquadric, hand=self.hand,
                                              candidates_m=candidates.points_m)
        timings["regions"] = time.perf_counter() - clock
        timings["total"] = time.perf_counter() - start
        return PredictionResult(name, frame_id, fitted, candidates, observation, prediction, grasps,
                                MappingProxyType(timings), cues=cues, tracking=tracking)


class _Prefetched:
    """A backbone whose output for one image is a future's; other images go to the backbone."""

    def __init__(self, backbone: Backbone, image: NDArray[np.uint8], future: Future[BackboneOutput]) -> None:
        self.backbone, self.image, self.future = backbone, image, future
        self.name, self.feature_dim = backbone.name, backbone.feature_dim
        self.has_imagenet_head = backbone.has_imagenet_head

    def __call__(self, images: Sequence[NDArray[np.uint8]]) -> BackboneOutput:
        if len(images) == 1 and images[0] is self.image:
            return self.future.result()
        return self.backbone(images)


_POOL: list[ThreadPoolExecutor] = []
_POOL_LOCK = threading.Lock()


def feature_pool() -> ThreadPoolExecutor:
    """The threads image features are computed in, started on first use."""
    with _POOL_LOCK:
        if not _POOL:
            _POOL.append(ThreadPoolExecutor(max_workers=2, thread_name_prefix="affordgrasp-features"))
        return _POOL[0]
