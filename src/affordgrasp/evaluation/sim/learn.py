"""Learning the region ranking from simulated grasps (Ardón, appendix A), and its
leave-one-object-out evaluation.

:func:`collect_outcomes` runs the pipeline on each view (thesis policy, no ranker), executes in
PyBullet the grasps of the first ``pool`` regions after the affordance constraint, once each,
and keeps every region's features (:func:`~affordgrasp.pipeline.ranking.region_features`) with
its outcome. :func:`leave_one_object_out` then learns a
:class:`~affordgrasp.pipeline.ranking.GraspRanker` without each object in turn and scores, on
that object's views, success@1 of the policy's first region against the ranker's pick among the
same executed regions; the outcomes are reused across folds, so the ranker is judged on the
very grasps the policy was.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from affordgrasp.batch.jobs import predict_builtin_view
from affordgrasp.datasets.builtin import BuiltinDataset, BuiltinView
from affordgrasp.errors import AffordGraspError, FitError, InputError
from affordgrasp.evaluation.sim.baselines import _from_poses
from affordgrasp.evaluation.sim.execute import SimOptions, execute_grasp
from affordgrasp.evaluation.sim.hand import palm_from_hand
from affordgrasp.evaluation.sim.objects import ObjectPhysics, SimObject
from affordgrasp.evaluation.sim.run import _object
from affordgrasp.pipeline.core import Pipeline
from affordgrasp.pipeline.ranking import FEATURE_NAMES, GraspRanker, region_features
from affordgrasp.progress import Progress

__all__ = ["GraspOutcomes", "LearnOptions", "collect_outcomes", "leave_one_object_out", "ranker_success",
           "train_ranker"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class LearnOptions:
    """``pool`` regions executed per view (the ranker's pool), the ranker's ``C``, the seed
    (view ``i`` draws from ``default_rng([seed, i])``, as :mod:`~affordgrasp.evaluation.sim.run`
    does), the trial's and the objects' settings."""

    pool: int = 5
    C: float = 1.0
    seed: int = 0
    sim: SimOptions = field(default_factory=SimOptions)
    physics: ObjectPhysics = field(default_factory=ObjectPhysics)

    def __post_init__(self) -> None:
        if not (isinstance(self.pool, int) and not isinstance(self.pool, bool) and self.pool >= 1):
            raise InputError(f"expected pool as a positive integer, got {self.pool!r}")
        if not (isinstance(self.C, int | float) and np.isfinite(self.C) and self.C > 0):
            raise InputError(f"expected C as a positive number, got {self.C!r}")


@dataclass(frozen=True, eq=False)
class GraspOutcomes:
    """Executed regions of many views, one row each, in each view's policy order.

    Attributes
    ----------
    features
        (n, f) float, columns :data:`~affordgrasp.pipeline.ranking.FEATURE_NAMES`.
    status
        (n,) str: ``"held"``, ``"dropped"``, ``"infeasible"`` or ``"error"``.
    view, obj
        (n,) str: the view's name and its object's.
    rank
        (n,) int: the region's place in the policy's list, 1 first.
    views_failed
        ``(view, reason)`` of the views without a prediction or an object to simulate.
    """

    features: NDArray[np.float64]
    status: NDArray[np.str_]
    view: NDArray[np.str_]
    obj: NDArray[np.str_]
    rank: NDArray[np.int64]
    views_failed: tuple[tuple[str, str], ...] = ()

    @property
    def held(self) -> NDArray[np.bool_]:
        return self.status == "held"

    @property
    def usable(self) -> NDArray[np.bool_]:
        """Rows with an outcome to learn from (not a grasp that could not be simulated)."""
        return self.status != "error"

    def subset(self, rows: NDArray[np.bool_]) -> GraspOutcomes:
        return GraspOutcomes(self.features[rows], self.status[rows], self.view[rows], self.obj[rows], self.rank[rows],
                             self.views_failed)

    def to_dict(self) -> dict[str, Any]:
        return {"features": list(FEATURE_NAMES), "views_failed": [list(v) for v in self.views_failed],
                "rows": [{"view": str(v), "object": str(o), "rank": int(r), "status": str(s),
                          "x": [float(a) for a in x]}
                         for v, o, r, s, x in zip(self.view, self.obj, self.rank, self.status, self.features,
                                                  strict=True)]}

    @classmethod
    def from_dict(cls, payload: dict[str, Any]) -> GraspOutcomes:
        """The outcomes of :meth:`to_dict`'s form (e.g. a saved run, to refit without simulating)."""
        if payload.get("features") != list(FEATURE_NAMES):
            raise InputError(f"expected outcomes with the features {', '.join(FEATURE_NAMES)}, "
                             f"got {payload.get('features')!r}")
        rows = payload.get("rows", [])
        return cls(np.array([r["x"] for r in rows], dtype=np.float64).reshape(-1, len(FEATURE_NAMES)),
                   np.array([r["status"] for r in rows], dtype=str), np.array([r["view"] for r in rows], dtype=str),
                   np.array([r["object"] for r in rows], dtype=str), np.array([r["rank"] for r in rows], dtype=np.int64),
                   tuple((v, e) for v, e in payload.get("views_failed", [])))


def _view_rows(dataset: BuiltinDataset, index: int, view: BuiltinView, pipeline: Pipeline, options: LearnOptions,
               cache: dict[str, SimObject | str]) -> tuple[list[tuple[str, str, int, str, NDArray[np.float64]]], str]:
    name = view.rgb_path.name.removesuffix("_crop.png")
    rng = np.random.default_rng([options.seed, index])
    try:
        result = predict_builtin_view(pipeline, view, room=None, name=view.object_name, rng=rng)
    except AffordGraspError as exc:
        return [], f"prediction: {exc}"
    obj = _object(dataset, view.object_name, options.physics, cache)
    if isinstance(obj, str):
        return [], obj
    after = result.grasps.after
    features = region_features(after, superquadric=result.fitted.superquadric, hand=pipeline.hand,
                               vertical=result.grasps.vertical, candidates_m=result.candidates.points_m)
    grasps = _from_poses([r.pose for r in after[: options.pool]], view.cam2table, "after")
    rows = []
    for grasp, x in zip(grasps, features, strict=False):
        outcome = execute_grasp(obj, grasp, options.sim, hand=pipeline.hand)
        rows.append((name, view.object_name, grasp.rank, outcome.status, x))
    return rows, ""


def collect_outcomes(dataset: BuiltinDataset, views: Sequence[tuple[int, BuiltinView]], pipeline: Pipeline, *,
                     options: LearnOptions = LearnOptions(), objects: dict[str, SimObject | str] | None = None,
                     progress: Progress | None = None) -> GraspOutcomes:
    """The first ``options.pool`` regions after the affordance constraint of every view of
    ``views`` (from :func:`~affordgrasp.evaluation.sim.run.select_views`), executed once each.

    ``pipeline`` should rank by the thesis's policy (no grasp ranker): the outcomes are what a
    ranker is learnt from and judged against. ``progress("simulating grasps", done, total)``
    is called after each view.

    Raises
    ------
    InputError
        The pipeline's hand is not the simulated Franka hand, or it already has a grasp ranker.
    """
    palm_from_hand(pipeline.hand)
    if getattr(pipeline, "grasp_ranker", None) is not None:
        raise InputError("expected a pipeline ranking by the thesis's policy, got one with a grasp ranker")
    cache: dict[str, SimObject | str] = {} if objects is None else objects
    rows, failed = [], []
    for done, (index, view) in enumerate(views, start=1):
        got, error = _view_rows(dataset, index, view, pipeline, options, cache)
        rows += got
        if error:
            logger.info("%s: %s", view.rgb_path.name, error)
            failed.append((view.rgb_path.name.removesuffix("_crop.png"), error))
        if progress is not None:
            progress("simulating grasps", done, len(views))
    return GraspOutcomes(np.array([r[4] for r in rows], dtype=np.float64).reshape(-1, len(FEATURE_NAMES)),
                         np.array([r[3] for r in rows], dtype=str), np.array([r[0] for r in rows], dtype=str),
                         np.array([r[1] for r in rows], dtype=str), np.array([r[2] for r in rows], dtype=np.int64),
                         tuple(failed))


def train_ranker(outcomes: GraspOutcomes, *, options: LearnOptions = LearnOptions(),
                 training: dict[str, Any] | None = None) -> GraspRanker:
    """A :class:`~affordgrasp.pipeline.ranking.GraspRanker` fitted on every usable row
    (held against dropped or infeasible).

    Raises
    ------
    FitError
        No outcome, or outcomes all of one kind.
    """
    usable = outcomes.subset(outcomes.usable)
    if len(usable.status) == 0:
        raise FitError("expected executed grasps to learn from, got none")
    note = {"grasps": int(len(usable.status)), "held": int(usable.held.sum()),
            "objects": sorted(set(usable.obj.tolist())), "views": int(len(set(usable.view.tolist()))),
            **(training or {})}
    return GraspRanker(C=options.C, pool=options.pool).fit(usable.features, usable.held, training=note)


def _first_held(outcomes: GraspOutcomes, ranker: GraspRanker | None) -> dict[str, tuple[bool, bool]]:
    """Per view: (did the first grasp hold, did any executed grasp hold), the first being the
    policy's or ``ranker``'s pick."""
    out = {}
    for view in dict.fromkeys(outcomes.view.tolist()):
        rows = np.flatnonzero(outcomes.view == view)
        rows = rows[np.argsort(outcomes.rank[rows], kind="stable")]
        pick = rows[0] if ranker is None else rows[ranker.order(outcomes.features[rows])[0]]
        out[view] = (bool(outcomes.held[pick]), bool(outcomes.held[rows].any()))
    return out


def ranker_success(outcomes: GraspOutcomes, ranker: GraspRanker) -> dict[str, Any]:
    """success@1 of the policy and of a given ``ranker`` (learnt elsewhere, e.g. on other
    objects) on the views of ``outcomes``, with the share where any executed region held."""
    policy, learnt = _first_held(outcomes, None), _first_held(outcomes, ranker)
    return {"views": len(policy), "policy_success_at_1": float(np.mean([v[0] for v in policy.values()])),
            "learnt_success_at_1": float(np.mean([v[0] for v in learnt.values()])),
            "pool_any_held": float(np.mean([v[1] for v in policy.values()]))}


def leave_one_object_out(outcomes: GraspOutcomes, *, options: LearnOptions = LearnOptions()) -> dict[str, Any]:
    """success@1 of the policy and of the ranker learnt without the object, per object and over
    all views (each view counted once), with the share of views where any executed region held
    (the most a re-ranking of the pool could reach). A fold whose training outcomes are all of
    one kind keeps the policy's order and is marked ``"fitted": False``.

    Raises
    ------
    InputError
        Fewer than two objects.
    """
    objects = sorted(set(outcomes.obj.tolist()))
    if len(objects) < 2:
        raise InputError(f"expected outcomes of at least two objects to leave one out, got {len(objects)}")
    per_object: dict[str, Any] = {}
    policy_all, learnt_all, pool_all = [], [], []
    for name in objects:
        mine = outcomes.obj == name
        try:
            ranker = train_ranker(outcomes.subset(~mine), options=options)
        except FitError:
            ranker = None
        here = outcomes.subset(mine)
        policy = _first_held(here, None)
        learnt = policy if ranker is None else _first_held(here, ranker)
        p = [policy[v][0] for v in policy]
        lr = [learnt[v][0] for v in policy]
        any_ = [policy[v][1] for v in policy]
        per_object[name] = {"views": len(p), "policy_success_at_1": float(np.mean(p)),
                            "learnt_success_at_1": float(np.mean(lr)), "pool_any_held": float(np.mean(any_)),
                            "fitted": ranker is not None}
        policy_all += p
        learnt_all += lr
        pool_all += any_
    return {"objects": len(objects), "views": len(policy_all), "pool": options.pool,
            "policy_success_at_1": float(np.mean(policy_all)), "learnt_success_at_1": float(np.mean(learnt_all)),
            "pool_any_held": float(np.mean(pool_all)), "per_object": per_object}
