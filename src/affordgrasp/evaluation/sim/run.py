"""Physics-checked grasps over the views of the built-in data set.

For every view: the pipeline (:func:`~affordgrasp.batch.jobs.predict_builtin_view`, camera
frame), up to ``top_k`` grasps of every method of :mod:`~affordgrasp.evaluation.sim.baselines`
taken into the table frame, each executed in PyBullet
(:func:`~affordgrasp.evaluation.sim.execute.execute_grasp`) on the object's mesh at its true
pose, and the affordance check of :mod:`~affordgrasp.evaluation.sim.checks`. View ``i`` draws
from ``numpy.random.default_rng([seed, i])``, so its results do not depend on which views run
with it. A view whose prediction fails, or whose object mesh cannot be read, is reported with
the reason and the others go on; so is a grasp that cannot be simulated.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from affordgrasp.batch.jobs import predict_builtin_view
from affordgrasp.datasets.builtin import BuiltinDataset, BuiltinView
from affordgrasp.errors import AffordGraspError, InputError
from affordgrasp.evaluation.sim.baselines import METHODS, AntipodalOptions, view_grasps
from affordgrasp.evaluation.sim.checks import CheckOptions, PartCheck, check_part
from affordgrasp.evaluation.sim.execute import GraspOutcome, SimGrasp, SimOptions, execute_grasp
from affordgrasp.evaluation.sim.hand import palm_from_hand
from affordgrasp.evaluation.sim.objects import ObjectPhysics, SimObject, sim_object
from affordgrasp.pipeline.core import Pipeline
from affordgrasp.progress import Progress

__all__ = ["GraspRecord", "SimEvaluationOptions", "ViewRecord", "evaluate_views", "select_views"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimEvaluationOptions:
    """What :func:`evaluate_views` runs: ``top_k`` grasps of each of ``methods``, the trial's,
    the object's, the checks' and the antipodal sampler's settings, and the seed."""

    top_k: int = 5
    methods: tuple[str, ...] = METHODS
    seed: int = 0
    sim: SimOptions = field(default_factory=SimOptions)
    physics: ObjectPhysics = field(default_factory=ObjectPhysics)
    checks: CheckOptions = field(default_factory=CheckOptions)
    antipodal: AntipodalOptions = field(default_factory=AntipodalOptions)

    def __post_init__(self) -> None:
        if not (isinstance(self.top_k, int) and self.top_k >= 1):
            raise InputError(f"expected top_k as a positive integer, got {self.top_k!r}")
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods:
            raise InputError(f"expected methods among {', '.join(METHODS)}, got {list(self.methods)}")


@dataclass(frozen=True, eq=False)
class GraspRecord:
    """One executed (or refused) grasp of one view."""

    method: str
    rank: int
    grasp: SimGrasp
    outcome: GraspOutcome
    check: PartCheck | None

    def to_dict(self) -> dict[str, Any]:
        o, c = self.outcome, self.check
        return {"method": self.method, "rank": self.rank, "status": o.status, "reason": o.reason,
                "feasible_flag": self.grasp.feasible, "width_m": self.grasp.width_m,
                "position_m": self.grasp.position_m.tolist(), "quaternion_xyzw": self.grasp.quaternion_xyzw.tolist(),
                "lifted_m": o.lifted_m, "tilt_deg": o.tilt_deg, "contact_both": o.contact_both,
                "part": None if c is None else c.part, "part_free": None if c is None else c.free,
                "upright": None if c is None else c.upright}


@dataclass(frozen=True, eq=False)
class ViewRecord:
    """One view: its grasps by method, or why it has none (``error``)."""

    name: str
    object_name: str
    affordances: tuple[str, ...]
    index: int
    grasps: tuple[GraspRecord, ...] = ()
    error: str = ""
    predicted_contain: bool | None = None

    def of(self, method: str) -> list[GraspRecord]:
        return sorted((g for g in self.grasps if g.method == method), key=lambda g: g.rank)

    def to_dict(self) -> dict[str, Any]:
        return {"view": self.name, "object": self.object_name, "affordances": list(self.affordances),
                "error": self.error, "predicted_contain": self.predicted_contain,
                "grasps": [g.to_dict() for g in self.grasps]}


def select_views(dataset: BuiltinDataset, *, split: str | None = "test", objects: Sequence[str] | None = None,
                 every: int = 1) -> list[tuple[int, BuiltinView]]:
    """``(index in the data set, view)`` of the views in ``split`` (all when None), of
    ``objects`` (all when None), every ``every``-th of each object."""
    if not (isinstance(every, int) and every >= 1):
        raise InputError(f"expected every as a positive integer, got {every!r}")
    if objects is not None:
        unknown = sorted(set(objects) - set(dataset.objects))
        if unknown:
            raise InputError(f"expected objects of the data set, got {', '.join(unknown)}")
    chosen, seen = [], {}
    for index, view in enumerate(dataset.views):
        if split is not None and view.annotation.split != split:
            continue
        if objects is not None and view.object_name not in objects:
            continue
        k = seen.get(view.object_name, 0)
        seen[view.object_name] = k + 1
        if k % every == 0:
            chosen.append((index, view))
    return chosen


def _object(dataset: BuiltinDataset, name: str, physics: ObjectPhysics, cache: dict[str, SimObject | str]
            ) -> SimObject | str:
    """The object for PyBullet, or the reason it cannot be had (kept per name)."""
    if name not in cache:
        obj = dataset.objects[name]
        try:
            cache[name] = sim_object(name, obj.mesh(), obj.annotation.texture, physics=physics)
        except AffordGraspError as exc:
            cache[name] = f"object mesh: {exc}"
    return cache[name]


def evaluate_views(dataset: BuiltinDataset, views: Sequence[tuple[int, BuiltinView]], pipeline: Pipeline, *,
                   options: SimEvaluationOptions = SimEvaluationOptions(),
                   objects: dict[str, SimObject | str] | None = None,
                   progress: Progress | None = None) -> list[ViewRecord]:
    """Every view of ``views`` (from :func:`select_views`) through the pipeline and PyBullet.

    ``objects`` may hold objects ready for PyBullet (or the reason one is not) by name, to
    reuse; ``progress("simulating grasps", done, total)`` is called after each view.

    Raises
    ------
    InputError
        The pipeline's hand is not the Franka hand the simulation has.
    """
    palm_from_hand(pipeline.hand)  # a hand other than the simulated Franka hand fails here, once
    cache: dict[str, SimObject | str] = {} if objects is None else objects
    records = []
    for done, (index, view) in enumerate(views, start=1):
        records.append(_view(dataset, index, view, pipeline, options, cache))
        if progress is not None:
            progress("simulating grasps", done, len(views))
    return records


def _view(dataset: BuiltinDataset, index: int, view: BuiltinView, pipeline: Pipeline,
          options: SimEvaluationOptions, cache: dict[str, SimObject | str]) -> ViewRecord:
    base = {"name": view.rgb_path.name.removesuffix("_crop.png"), "object_name": view.object_name,
            "affordances": view.annotation.affordances, "index": index}
    rng = np.random.default_rng([options.seed, index])
    try:
        result = predict_builtin_view(pipeline, view, room=None, name=view.object_name, rng=rng)
        points_table = view.load_cloud(frame="table").points_m
    except AffordGraspError as exc:
        logger.info("%s: prediction failed: %s", base["name"], exc)
        return ViewRecord(**base, error=f"prediction: {exc}")
    grasps = view_grasps(result, view.cam2table, points_table, pipeline.hand, k=options.top_k,
                         methods=options.methods, rng=rng, antipodal=options.antipodal)
    obj = _object(dataset, view.object_name, options.physics, cache)
    records = []
    for method in options.methods:
        for grasp in grasps[method]:
            if isinstance(obj, str):
                records.append(GraspRecord(method, grasp.rank, grasp, GraspOutcome("error", obj), None))
                continue
            outcome = execute_grasp(obj, grasp, options.sim, hand=pipeline.hand)
            check = (check_part(view.annotation.affordances, obj, outcome.finger_points_m, outcome.tilt_deg,
                                options.checks) if outcome.status in ("held", "dropped") else None)
            records.append(GraspRecord(method, grasp.rank, grasp, outcome, check))
    return ViewRecord(**base, grasps=tuple(records), predicted_contain=bool(result.grasps.contain))
